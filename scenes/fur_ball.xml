<?xml version="1.0" encoding="utf-8"?>
<!-- Fur ball (paper Fig. 2): a unit sphere H with its centre as skeleton, perturbed by
     cellular noise evaluated at R (phi_at="boundary"), so every structure is projected
     towards the skeleton and becomes a radial hair.
     mi-hypertex render scenes/fur_ball.xml -o out/fur_ball.exr -->
<scene version="3.0.0">
    <default name="spp" value="16"/>
    <default name="resx" value="256"/>
    <default name="resy" value="256"/>
    <default name="alpha" value="0.9"/>
    <default name="density" value="30"/>
    <default name="hair_frequency" value="14"/>
    <default name="integrator" value="hypertexture_volpath"/>

    <integrator type="$integrator">
        <integer name="max_depth" value="6"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="34"/>
        <transform name="to_world">
            <lookat origin="0, 1.2, 6.2" target="0, 0, 0" up="0, 1, 0"/>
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
        <rgb name="radiance" value="0.25, 0.28, 0.32"/>
    </emitter>
    <emitter type="directional">
        <vector name="direction" value="-0.6, -0.7, -0.5"/>
        <rgb name="irradiance" value="3.2, 3.0, 2.7"/>
    </emitter>

    <!-- The container must enclose H grown by 1 + alpha about the skeleton. -->
    <shape type="sphere">
        <float name="radius" value="2.0"/>
        <bsdf type="null"/>
        <medium type="hypertexture" name="interior">
            <shape type="sphere" name="boundary"/>
            <string name="skeleton" value="point 0 0 0"/>
            <texture type="noise" name="perturbation">
                <string name="basis" value="worley"/>
                <string name="fractal" value="none"/>
                <float name="frequency" value="$hair_frequency"/>
                <float name="amplitude" value="2.5"/>
                <integer name="seed" value="3"/>
            </texture>
            <float name="alpha" value="$alpha"/>
            <string name="phi_at" value="boundary"/>
            <string name="profile" value="linear"/>
            <float name="density" value="$density"/>
            <rgb name="albedo_skeleton" value="0.35, 0.18, 0.07"/>
            <rgb name="albedo_boundary" value="0.95, 0.80, 0.55"/>
            <phase type="hg">
                <float name="g" value="0.3"/>
            </phase>
        </medium>
    </shape>

    <shape type="rectangle">
        <transform name="to_world">
            <scale value="8"/>
            <rotate x="1" angle="-90"/>
            <translate y="-1.95"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.45, 0.45, 0.42"/>
        </bsdf>
    </shape>
</scene>
