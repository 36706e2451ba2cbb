<?xml version="1.0" encoding="utf-8"?>
<!-- Bumpy ball (paper Fig. 2, picks): a unit sphere H with its centre as skeleton and a
     cellular noise evaluated at R (phi_at="boundary"), so W depends on the direction only
     and every bump becomes a radial pick: the surface is the sphere of radius
     sigma = 1 - alpha/2 (Phi - 1), 1 + alpha at the feature points (Phi = -1), 1 where
     Phi is clamped to +1.  A hard hypertexture: the W = 0 surface extracted as a mesh
     (hypertexture_surface) with a plastic BSDF, rendered by Mitsuba's path integrator.
     mi-hypertex render scenes/bumpy_ball.xml -o out/bumpy_ball.exr -->
<scene version="3.0.0">
    <default name="spp" value="32"/>
    <default name="resx" value="320"/>
    <default name="resy" value="256"/>
    <default name="alpha" value="0.5"/>
    <default name="frequency" value="5"/>
    <default name="amplitude" value="1.6"/>
    <default name="resolution" value="160"/>

    <integrator type="path">
        <integer name="max_depth" value="6"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="36"/>
        <transform name="to_world">
            <lookat origin="0, 1.6, 6.0" target="0, -0.05, 0" up="0, 1, 0"/>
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
        <rgb name="radiance" value="0.22, 0.24, 0.28"/>
    </emitter>
    <emitter type="directional">
        <vector name="direction" value="-0.55, -0.75, -0.4"/>
        <rgb name="irradiance" value="3.0, 2.85, 2.6"/>
    </emitter>

    <shape type="hypertexture_surface">
        <integer name="resolution" value="$resolution"/>
        <medium type="hypertexture" name="field">
            <shape type="sphere" name="boundary"/>
            <string name="skeleton" value="point 0 0 0"/>
            <texture type="noise" name="perturbation">
                <string name="basis" value="worley"/>
                <string name="fractal" value="none"/>
                <float name="frequency" value="$frequency"/>
                <float name="amplitude" value="$amplitude"/>
                <integer name="seed" value="7"/>
            </texture>
            <float name="alpha" value="$alpha"/>
            <string name="phi_at" value="boundary"/>
        </medium>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.62, 0.16, 0.08"/>
            <float name="alpha" value="0.12"/>
        </bsdf>
    </shape>

    <shape type="rectangle">
        <transform name="to_world">
            <scale value="10"/>
            <rotate x="1" angle="-90"/>
            <translate y="-1.5"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.45, 0.45, 0.42"/>
        </bsdf>
    </shape>
</scene>
