<?xml version="1.0" encoding="utf-8"?>
<!-- A fuzzy noisy ball, the fitting benchmark's medium (issue 12): a unit sphere H with
     its centre as skeleton, Perlin fBm evaluated at P, the linear profile (soft, every
     parameter moves the image smoothly), a grey albedo, lit by an environment and a
     directional light.  Continuous parameters to fit: alpha, density, albedo,
     frequency, amplitude, offset, gain, lacunarity, exponent (with profile=power).
     mi-hypertex render scenes/fuzzy_ball.xml -o out/fuzzy_ball.exr -->
<scene version="3.0.0">
    <default name="spp" value="16"/>
    <default name="resx" value="48"/>
    <default name="resy" value="48"/>
    <default name="alpha" value="0.6"/>
    <default name="density" value="8"/>
    <default name="albedo" value="0.7"/>
    <default name="frequency" value="2"/>
    <default name="amplitude" value="1"/>
    <default name="profile" value="linear"/>
    <default name="majorant_grid" value="false"/>
    <default name="max_depth" value="4"/>
    <default name="sky" value="0.3"/>

    <default name="integrator" value="hypertexture_volpath"/>

    <integrator type="$integrator">
        <integer name="max_depth" value="$max_depth"/>
        <boolean name="majorant_grid" value="$majorant_grid"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="30"/>
        <transform name="to_world">
            <lookat origin="0, 0.5, 5.5" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <sensor type="perspective">
        <float name="fov" value="30"/>
        <transform name="to_world">
            <lookat origin="5.5, 0.5, 0.5" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <sensor type="perspective">
        <float name="fov" value="30"/>
        <transform name="to_world">
            <lookat origin="0.4, 5.2, 1.8" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <emitter type="constant">
        <rgb name="radiance" value="$sky"/>
    </emitter>
    <emitter type="directional">
        <vector name="direction" value="-0.6, -0.7, -0.5"/>
        <rgb name="irradiance" value="2.5, 2.4, 2.2"/>
    </emitter>

    <!-- The container must enclose H grown by 1 + alpha about the skeleton. -->
    <shape type="sphere">
        <float name="radius" value="2.0"/>
        <bsdf type="null"/>
        <medium type="hypertexture" name="interior">
            <shape type="sphere" name="boundary"/>
            <string name="skeleton" value="point 0 0 0"/>
            <texture type="noise" name="perturbation">
                <string name="basis" value="perlin"/>
                <string name="fractal" value="fbm"/>
                <integer name="octaves" value="3"/>
                <float name="frequency" value="$frequency"/>
                <float name="amplitude" value="$amplitude"/>
                <integer name="seed" value="4"/>
            </texture>
            <float name="alpha" value="$alpha"/>
            <string name="phi_at" value="point"/>
            <string name="profile" value="$profile"/>
            <float name="density" value="$density"/>
            <float name="albedo" value="$albedo"/>
        </medium>
    </shape>
</scene>
