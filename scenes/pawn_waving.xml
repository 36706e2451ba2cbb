<?xml version="1.0" encoding="utf-8"?>
<!-- Waving pawn (paper Fig. 9 and 11): a furry pawn of revolution (scenes/meshes/pawn.ply,
     made by scripts/make_deform_meshes.py) with a segment skeleton on its axis, deformed
     by mass-spring particles in a low-frequency noise wind.  The stiffness grows
     exponentially towards the axis, so the core stays rigid and the extremities wave.
     mi-hypertex render scenes/pawn_waving.xml -o out/pawn_waving.exr -D time=2
     mi-hypertex preview scenes/pawn_waving.xml --frames 48 -o out/pawn_preview -->
<scene version="3.0.0">
    <default name="spp" value="16"/>
    <default name="resx" value="192"/>
    <default name="resy" value="256"/>
    <default name="time" value="1.5"/>
    <default name="stiffness" value="10"/>
    <default name="stiffness_axis" value="1000"/>
    <default name="modulation" value="exponential"/>
    <default name="friction" value="1.5"/>
    <default name="mass" value="1"/>
    <default name="wind_strength" value="2"/>
    <default name="wind_frequency" value="0.6"/>
    <default name="wind_rate" value="0.6"/>
    <default name="scheme" value="exact"/>
    <default name="spacing" value="0.12"/>
    <default name="alpha" value="0.45"/>
    <default name="density" value="30"/>
    <default name="integrator" value="hypertexture_volpath"/>

    <integrator type="$integrator">
        <integer name="max_depth" value="6"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="27"/>
        <transform name="to_world">
            <lookat origin="0, 1.4, 6.4" target="0, 0.95, 0" up="0, 1, 0"/>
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
        <rgb name="radiance" value="0.25, 0.27, 0.3"/>
    </emitter>
    <emitter type="directional">
        <vector name="direction" value="-0.5, -0.6, -0.6"/>
        <rgb name="irradiance" value="3.0, 2.9, 2.6"/>
    </emitter>

    <!-- The container encloses H grown by 1 + alpha about the skeleton plus the motion. -->
    <shape type="cube">
        <transform name="to_world">
            <scale x="2.4" y="2.5" z="2.4"/>
            <translate y="0.9"/>
        </transform>
        <bsdf type="null"/>
        <medium type="hypertexture" name="interior">
            <shape type="ply" name="boundary">
                <string name="filename" value="meshes/pawn.ply"/>
            </shape>
            <string name="skeleton" value="segment 0 0.12 0 0 1.5 0"/>
            <texture type="noise" name="perturbation">
                <string name="basis" value="worley"/>
                <string name="fractal" value="none"/>
                <float name="frequency" value="11"/>
                <float name="amplitude" value="2.5"/>
                <integer name="seed" value="5"/>
            </texture>
            <float name="alpha" value="$alpha"/>
            <string name="phi_at" value="boundary"/>
            <string name="profile" value="linear"/>
            <float name="density" value="$density"/>
            <rgb name="albedo_skeleton" value="0.25, 0.12, 0.05"/>
            <rgb name="albedo_boundary" value="0.92, 0.82, 0.6"/>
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
                <vector name="wind_direction" x="0.8" y="0" z="0.3"/>
                <float name="time" value="$time"/>
            </texture>
        </medium>
    </shape>
</scene>
