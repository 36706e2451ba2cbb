<?xml version="1.0" encoding="utf-8"?>
<!-- Teapot disintegration (paper Fig. 1 right, Fig. 10 top): the closed Utah teapot
     (scenes/meshes/teapot.ply, built from Newell's patches by
     `scripts/make_teapot_mesh.py`) with a skeleton along its axis, spout and
     handle (Fig. 1 left).  A solid noise evaluated at P perturbs W; with a hard profile
     the region between H and H grown by 1 + alpha breaks into disconnected blobs that
     get denser towards the skeleton.
     mi-hypertex render scenes/teapot_disintegration.xml -o out/teapot_disintegration.exr
     Animated (Fig. 10 top, alpha from 0 to 1: scenes/teapot_disintegration.anim.json):
     mi-hypertex animate scenes/teapot_disintegration.xml -o out/teapot_disintegration -->
<scene version="3.0.0">
    <default name="spp" value="32"/>
    <default name="resx" value="384"/>
    <default name="resy" value="256"/>
    <default name="alpha" value="0.6"/>
    <default name="density" value="80"/>
    <default name="frequency" value="5"/>
    <default name="profile" value="hard"/>

    <default name="integrator" value="hypertexture_volpath"/>

    <integrator type="$integrator">
        <integer name="max_depth" value="6"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="38"/>
        <transform name="to_world">
            <lookat origin="1.2, 3.2, 7.5" target="0.1, 0.7, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
            <rfilter type="gaussian"/>
        </film>
    </sensor>

    <emitter type="constant">
        <rgb name="radiance" value="0.35, 0.37, 0.42"/>
    </emitter>
    <emitter type="directional">
        <vector name="direction" value="-0.5, -0.8, -0.35"/>
        <rgb name="irradiance" value="3.0, 2.8, 2.5"/>
    </emitter>

    <!-- The container encloses the medium's bounds (medium.bbox()) for every alpha up to
         1, so that scenes/teapot_disintegration.anim.json can take alpha from 0 to 1. -->
    <shape type="cube">
        <transform name="to_world">
            <scale value="4.6, 2.25, 2.01"/>
            <translate value="0.128, 0.7625, 0"/>
        </transform>
        <bsdf type="null"/>
        <medium type="hypertexture" name="interior">
            <shape type="ply" name="boundary">
                <string name="filename" value="meshes/teapot.ply"/>
            </shape>
            <string name="skeleton" value="meshes/teapot_skeleton.obj"/>
            <texture type="noise" name="perturbation">
                <string name="basis" value="perlin"/>
                <string name="fractal" value="fbm"/>
                <integer name="octaves" value="3"/>
                <float name="frequency" value="$frequency"/>
                <float name="amplitude" value="1.6"/>
                <integer name="seed" value="11"/>
            </texture>
            <float name="alpha" value="$alpha"/>
            <string name="phi_at" value="point"/>
            <string name="profile" value="$profile"/>
            <float name="density" value="$density"/>
            <rgb name="albedo_skeleton" value="0.55, 0.32, 0.18"/>
            <rgb name="albedo_boundary" value="0.85, 0.80, 0.72"/>
        </medium>
    </shape>

    <shape type="rectangle">
        <transform name="to_world">
            <scale value="10"/>
            <rotate x="1" angle="-90"/>
            <translate y="-0.1"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.4, 0.42, 0.45"/>
        </bsdf>
    </shape>
</scene>
