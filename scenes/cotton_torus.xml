<?xml version="1.0" encoding="utf-8"?>
<!-- Cotton torus (paper Fig. 6): a soft, translucent texel skin on a torus.  The torus
     mesh H (scenes/meshes/torus.ply, ring radius 1, tube radius 0.35, made by
     scripts/make_skin_meshes.py) is the projection primitive (projection="skin"): H'
     is H offset by span along its vertex normals, W = 1 on H, 0 on H', and a Perlin
     turbulence at P (alpha 1) frays the skin into cotton-like tufts; linear profile,
     bright albedo, forward-scattering phase.  The skin is a hollow shell (W = -1 below
     H), so the torus itself is also an opaque core inside the medium: its exterior is
     the same medium (ref), so light bounced off it keeps travelling through the cotton.
     The fold check passes: span·(1 + alpha) = 0.4 is below the hole radius 0.65.
     mi-hypertex render scenes/cotton_torus.xml -o out/cotton_torus.exr -->
<scene version="3.0.0">
    <default name="spp" value="32"/>
    <default name="resx" value="256"/>
    <default name="resy" value="192"/>
    <default name="span" value="0.2"/>
    <default name="alpha" value="1.0"/>
    <default name="density" value="10"/>
    <default name="frequency" value="6"/>
    <default name="max_depth" value="8"/>
    <default name="amplitude" value="1.0"/>
    <default name="phi_at" value="point"/>

    <default name="integrator" value="hypertexture_volpath"/>

    <integrator type="$integrator">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="38"/>
        <transform name="to_world">
            <lookat origin="0, 3.3, 5.8" target="0, -0.15, 0" up="0, 1, 0"/>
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
        <rgb name="radiance" value="0.22, 0.25, 0.30"/>
    </emitter>
    <emitter type="directional">
        <vector name="direction" value="-0.5, -0.8, -0.35"/>
        <rgb name="irradiance" value="3.0, 2.85, 2.6"/>
    </emitter>

    <medium type="hypertexture" id="cotton">
        <shape type="ply" name="boundary">
            <string name="filename" value="meshes/torus.ply"/>
        </shape>
        <string name="projection" value="skin"/>
        <float name="span" value="$span"/>
        <texture type="noise" name="perturbation">
            <string name="basis" value="perlin"/>
            <string name="fractal" value="turbulence"/>
            <integer name="octaves" value="4"/>
            <float name="frequency" value="$frequency"/>
            <float name="amplitude" value="$amplitude"/>
            <integer name="seed" value="5"/>
        </texture>
        <float name="alpha" value="$alpha"/>
        <string name="phi_at" value="$phi_at"/>
        <string name="profile" value="linear"/>
        <float name="density" value="$density"/>
        <rgb name="albedo_skeleton" value="0.93, 0.90, 0.86"/>
        <rgb name="albedo_boundary" value="0.99, 0.98, 0.96"/>
        <phase type="hg">
            <float name="g" value="0.4"/>
        </phase>
    </medium>

    <!-- The container encloses H grown by (1 + alpha)·span along the normals. -->
    <shape type="cube">
        <transform name="to_world">
            <scale x="1.9" y="0.95" z="1.9"/>
        </transform>
        <bsdf type="null"/>
        <ref name="interior" id="cotton"/>
    </shape>

    <!-- The opaque core: the torus itself, inside the cotton. -->
    <shape type="ply">
        <string name="filename" value="meshes/torus.ply"/>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.55, 0.12, 0.10"/>
        </bsdf>
        <ref name="exterior" id="cotton"/>
    </shape>

    <shape type="rectangle">
        <transform name="to_world">
            <scale value="8"/>
            <rotate x="1" angle="-90"/>
            <translate y="-1.0"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.45, 0.45, 0.42"/>
        </bsdf>
    </shape>
</scene>
