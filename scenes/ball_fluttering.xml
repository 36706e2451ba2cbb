<?xml version="1.0" encoding="utf-8"?>
<!-- Fluttering fur ball (paper Fig. 12 left): the fur ball of Fig. 2 deformed by
     mass-spring particles in a wind of higher spatial and temporal frequency than the
     waving pawn's, so the hairs flutter instead of swaying.
     mi-hypertex render scenes/ball_fluttering.xml -o out/ball_fluttering.exr -D time=1
     mi-hypertex simulate scenes/ball_fluttering.xml --frames 48 -o out/ball.npz -->
<scene version="3.0.0">
    <default name="spp" value="16"/>
    <default name="resx" value="256"/>
    <default name="resy" value="256"/>
    <default name="time" value="1.0"/>
    <default name="stiffness" value="12"/>
    <default name="stiffness_axis" value="1200"/>
    <default name="modulation" value="exponential"/>
    <default name="friction" value="1.0"/>
    <default name="mass" value="1"/>
    <default name="wind_strength" value="3"/>
    <default name="wind_frequency" value="2.0"/>
    <default name="wind_rate" value="2.5"/>
    <default name="scheme" value="exact"/>
    <default name="spacing" value="0.15"/>
    <default name="alpha" value="0.8"/>
    <default name="density" value="30"/>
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

    <!-- The container encloses H grown by 1 + alpha about the skeleton plus the motion. -->
    <shape type="cube">
        <transform name="to_world">
            <scale value="2.6"/>
        </transform>
        <bsdf type="null"/>
        <medium type="hypertexture" name="interior">
            <shape type="sphere" name="boundary"/>
            <string name="skeleton" value="point 0 0 0"/>
            <texture type="noise" name="perturbation">
                <string name="basis" value="worley"/>
                <string name="fractal" value="none"/>
                <float name="frequency" value="14"/>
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
            <texture type="particle_deformation" name="deformation">
                <string name="scheme" value="$scheme"/>
                <float name="spacing" value="$spacing"/>
                <float name="mass" value="$mass"/>
                <float name="stiffness" value="$stiffness"/>
                <float name="stiffness_axis" value="$stiffness_axis"/>
                <string name="modulation" value="$modulation"/>
                <float name="friction" value="$friction"/>
                <float name="wind_strength" value="$wind_strength"/>
                <float name="wind_frequency" value="$wind_frequency"/>
                <float name="wind_rate" value="$wind_rate"/>
                <vector name="wind_direction" x="0.6" y="0.1" z="0.2"/>
                <integer name="wind_seed" value="7"/>
                <float name="time" value="$time"/>
            </texture>
        </medium>
    </shape>
</scene>
