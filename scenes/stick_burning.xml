<?xml version="1.0" encoding="utf-8"?>
<!-- Burning stick (paper Fig. 12 right): a wooden stick (scenes/meshes/stick.ply, made by
     scripts/make_deform_meshes.py) standing in the ground, wrapped in a flame whose
     envelope H narrows to a point above it (scenes/meshes/flame.ply, made by
     scripts/make_fire_meshes.py), with a segment skeleton on the stick's axis and a
     squared turbulence perturbation (of cellular noise, negated: σ = 1 + α·t², tongues
     where the turbulence t is strong), stretched vertically.
     The deformation runs in 'burning' mode: no springs, the particles are pushed away
     from the axis and lifted (gravity up, as buoyancy), and only the perturbation is
     deformed, not the object.  The fire colours: a blackbody whose temperature ramps
     along W from t_core at the skeleton to t_tip at H (σa·Le, rendered by
     hypertexture_volpath, which also lights the stick and the ground with it; Mitsuba's
     own integrators ignore medium emission), with little scattering.
     mi-hypertex render scenes/stick_burning.xml -o out/stick_burning.exr -D time=1 -->
<scene version="3.0.0">
    <default name="spp" value="16"/>
    <default name="resx" value="160"/>
    <default name="resy" value="256"/>
    <default name="time" value="2.0"/>
    <default name="burn_strength" value="1.5"/>
    <default name="buoyancy" value="1.5"/>
    <default name="friction" value="2.0"/>
    <default name="mass" value="1"/>
    <default name="wind_strength" value="0.5"/>
    <default name="wind_frequency" value="1.5"/>
    <default name="wind_rate" value="2.0"/>
    <default name="spacing" value="0.08"/>
    <default name="alpha" value="1.0"/>
    <default name="density" value="5"/>
    <default name="flame_frequency" value="4"/>
    <default name="flame_frequency_y" value="1.2"/>
    <default name="flame_amplitude" value="-1"/>
    <default name="flame_basis" value="worley"/>
    <default name="phi_at" value="boundary"/>
    <default name="flame_octaves" value="2"/>
    <default name="flame_fractal" value="squared_turbulence"/>
    <default name="profile" value="power"/>
    <default name="envelope" value="1.6"/>
    <default name="integrator" value="hypertexture_volpath"/>
    <default name="brightness" value="2.0"/>
    <default name="t_core" value="1900"/>
    <default name="t_tip" value="850"/>

    <integrator type="$integrator">
        <integer name="max_depth" value="4"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="27"/>
        <transform name="to_world">
            <lookat origin="0, 0.9, 7.0" target="0, 0.6, 0" up="0, 1, 0"/>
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
        <rgb name="radiance" value="0.006, 0.008, 0.016"/>
    </emitter>

    <shape type="rectangle" id="ground">
        <transform name="to_world">
            <rotate x="1" angle="-90"/>
            <scale value="6"/>
            <translate y="-0.6"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.3, 0.26, 0.2"/>
        </bsdf>
    </shape>
    <shape type="ply" id="stick">
        <string name="filename" value="meshes/stick.ply"/>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.12, 0.07, 0.04"/>
        </bsdf>
    </shape>

    <!-- The container encloses H grown by 1 + alpha about the skeleton. -->
    <shape type="cube">
        <transform name="to_world">
            <scale x="1.6" y="3.5" z="1.6"/>
            <translate y="0.8"/>
        </transform>
        <bsdf type="null"/>
        <medium type="hypertexture" name="interior">
            <!-- H: a flame envelope around the stick, narrowing to a point above it -->
            <shape type="ply" name="boundary">
                <string name="filename" value="meshes/flame.ply"/>
                <transform name="to_world">
                    <scale x="$envelope" y="1.9" z="$envelope"/>
                    <translate y="-0.75"/>
                </transform>
            </shape>
            <string name="skeleton" value="segment 0 -0.5 0 0 0.75 0"/>
            <texture type="noise" name="perturbation">
                <string name="basis" value="$flame_basis"/>
                <string name="fractal" value="$flame_fractal"/>
                <integer name="octaves" value="$flame_octaves"/>
                <vector name="frequency" x="$flame_frequency" y="$flame_frequency_y" z="$flame_frequency"/>
                <float name="amplitude" value="$flame_amplitude"/>
                <integer name="seed" value="11"/>
            </texture>
            <float name="alpha" value="$alpha"/>
            <string name="phi_at" value="$phi_at"/>
            <string name="profile" value="$profile"/>
            <float name="exponent" value="1.5"/>
            <float name="density" value="$density"/>
            <float name="albedo" value="0.1"/>
            <float name="temperature_skeleton" value="$t_core"/>
            <float name="temperature_boundary" value="$t_tip"/>
            <float name="emission_scale" value="$brightness"/>
            <texture type="particle_deformation" name="deformation">
                <string name="mode" value="burning"/>
                <float name="spacing" value="$spacing"/>
                <float name="mass" value="$mass"/>
                <float name="burn_strength" value="$burn_strength"/>
                <vector name="gravity" x="0" y="$buoyancy" z="0"/>
                <float name="friction" value="$friction"/>
                <float name="wind_strength" value="$wind_strength"/>
                <float name="wind_frequency" value="$wind_frequency"/>
                <float name="wind_rate" value="$wind_rate"/>
                <vector name="wind_direction" x="0" y="0" z="0"/>
                <float name="time" value="$time"/>
            </texture>
        </medium>
    </shape>
</scene>
