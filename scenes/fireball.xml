<?xml version="1.0" encoding="utf-8"?>
<!-- Fireball (Perlin & Hoffert 1989 style; paper Fig. 12 right for the colours): a unit
     sphere H with its centre as skeleton; Perlin turbulence T (5 octaves) evaluated at P
     with a negative amplitude, Phi = clamp(-1.2 (2T - 1)), so Phi = 1 (sigma = 1, the
     sphere) where the turbulence is calm and Phi falls towards -1 (sigma up to 1 + alpha)
     at its peaks: tongues of flame leave the sphere.  A power density profile thins them
     towards their tips; the medium emits a blackbody whose temperature ramps along W from
     the hot core (t_core, yellow-white at the skeleton) to the cool rim (t_rim, deep red at
     W = 0), normalised to luminance 1 and scaled by emission_scale; little scattering.
     The turbulence is stretched vertically (a lower frequency along y), so the tongues
     rise; the ball hovers over the ground, which it lights (hypertexture_volpath's
     emission sampling; only hypertexture_volpath renders medium emission).
     mi-hypertex render scenes/fireball.xml -o out/fireball.exr -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="resx" value="256"/>
    <default name="resy" value="256"/>
    <default name="alpha" value="1.0"/>
    <default name="density" value="6"/>
    <default name="t_core" value="2200"/>
    <default name="t_rim" value="900"/>
    <default name="brightness" value="0.9"/>
    <default name="frequency" value="2.5"/>
    <default name="frequency_y" value="1.2"/>
    <default name="phi_at" value="point"/>
    <default name="fractal" value="turbulence"/>
    <default name="amplitude" value="-1.2"/>
    <default name="profile" value="power"/>

    <default name="integrator" value="hypertexture_volpath"/>

    <integrator type="$integrator">
        <integer name="max_depth" value="4"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="34"/>
        <transform name="to_world">
            <lookat origin="0, 0.6, 7.0" target="0, -0.3, 0" up="0, 1, 0"/>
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
        <rgb name="radiance" value="0.01, 0.012, 0.02"/>
    </emitter>

    <shape type="rectangle" id="ground">
        <transform name="to_world">
            <rotate x="1" angle="-90"/>
            <scale value="10"/>
            <translate y="-2.1"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.35, 0.3, 0.25"/>
        </bsdf>
    </shape>

    <!-- The container must enclose H grown by 1 + alpha about the skeleton. -->
    <shape type="sphere" id="fireball">
        <float name="radius" value="2.05"/>
        <bsdf type="null"/>
        <medium type="hypertexture" name="interior">
            <shape type="sphere" name="boundary"/>
            <string name="skeleton" value="point 0 0 0"/>
            <texture type="noise" name="perturbation">
                <string name="basis" value="perlin"/>
                <string name="fractal" value="$fractal"/>
                <integer name="octaves" value="5"/>
                <vector name="frequency" x="$frequency" y="$frequency_y" z="$frequency"/>
                <float name="amplitude" value="$amplitude"/>
                <integer name="seed" value="7"/>
            </texture>
            <float name="alpha" value="$alpha"/>
            <string name="phi_at" value="$phi_at"/>
            <string name="profile" value="$profile"/>
            <float name="exponent" value="1.5"/>
            <float name="density" value="$density"/>
            <float name="albedo" value="0.15"/>
            <float name="temperature_skeleton" value="$t_core"/>
            <float name="temperature_boundary" value="$t_rim"/>
            <float name="emission_scale" value="$brightness"/>
        </medium>
    </shape>
</scene>
