<?xml version="1.0" encoding="utf-8"?>
<!-- Fur pawn in the wind (paper §2.2 + §3, issue 17): a texel skin of depth span on a
     non-convex pawn of smooth profile (scenes/meshes/pawn_fur.ply, made by
     scripts/make_deform_meshes.py; its skin folds above a height of 0.21, the concave
     neck's radius), cellular noise at R (phi_at="boundary") cutting the skin into hairs,
     and a particle_deformation inside the skin: particles in the prisms, a column over
     every vertex from root to tip and a halo around them, stiffness rooted at H
     (stiffness_axis) and soft at the tips (stiffness, u = h/h_top), pushed by a
     low-frequency noise wind.  Every time step checks that the deformation does not
     fold the skin (a clear error names the forces and the fold-free factor otherwise).
     majorant_resolution 24: a deforming skin rebuilds its majorant grid every frame
     (boxes shifted by the offset range of Ω⁻¹), 30 CPU s at 64 against 0.03 s at 24,
     for a render 1.7× slower (benchmarks/bench_skin_deform.py).
     mi-hypertex render scenes/pawn_fur.xml -o out/pawn_fur.exr -D time=1.5
     mi-hypertex animate scenes/pawn_fur.xml scenes/pawn_fur.anim.json -o out/pawn_fur.gif -->
<scene version="3.0.0">
    <default name="spp" value="16"/>
    <default name="resx" value="192"/>
    <default name="resy" value="256"/>
    <default name="time" value="1.5"/>
    <default name="span" value="0.1"/>
    <default name="alpha" value="0.8"/>
    <default name="density" value="40"/>
    <default name="hair_frequency" value="20"/>
    <default name="stiffness" value="10"/>
    <default name="stiffness_axis" value="40"/>
    <default name="friction" value="0.6"/>
    <default name="wind_strength" value="0.5"/>
    <default name="wind_frequency" value="0.8"/>
    <default name="wind_rate" value="1.5"/>
    <default name="spacing" value="0.05"/>
    <default name="cutoff" value="0.12"/>
    <default name="majorant_resolution" value="24"/>
    <default name="integrator" value="hypertexture_volpath"/>

    <integrator type="$integrator">
        <integer name="max_depth" value="6"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="27"/>
        <transform name="to_world">
            <lookat origin="0, 1.4, 5.6" target="0, 0.88, 0" up="0, 1, 0"/>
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

    <medium type="hypertexture" id="fur">
        <shape type="ply" name="boundary">
            <string name="filename" value="meshes/pawn_fur.ply"/>
        </shape>
        <string name="projection" value="skin"/>
        <float name="span" value="$span"/>
        <texture type="noise" name="perturbation">
            <string name="basis" value="worley"/>
            <string name="fractal" value="none"/>
            <float name="frequency" value="$hair_frequency"/>
            <float name="amplitude" value="2.5"/>
            <integer name="seed" value="5"/>
        </texture>
        <float name="alpha" value="$alpha"/>
        <string name="phi_at" value="boundary"/>
        <string name="profile" value="linear"/>
        <float name="density" value="$density"/>
        <integer name="majorant_resolution" value="$majorant_resolution"/>
        <rgb name="albedo_skeleton" value="0.30, 0.16, 0.07"/>
        <rgb name="albedo_boundary" value="0.93, 0.84, 0.64"/>
        <texture type="particle_deformation" name="deformation">
            <float name="spacing" value="$spacing"/>
            <float name="cutoff" value="$cutoff"/>
            <float name="stiffness" value="$stiffness"/>
            <float name="stiffness_axis" value="$stiffness_axis"/>
            <string name="modulation" value="exponential"/>
            <float name="friction" value="$friction"/>
            <float name="wind_strength" value="$wind_strength"/>
            <float name="wind_frequency" value="$wind_frequency"/>
            <float name="wind_rate" value="$wind_rate"/>
            <vector name="wind_direction" x="0.3" y="0" z="0.1"/>
            <float name="time" value="$time"/>
        </texture>
    </medium>

    <!-- The container encloses the skin (H offset by (1 + alpha)·span) plus the motion. -->
    <shape type="cube">
        <transform name="to_world">
            <scale x="0.95" y="1.14" z="0.95"/>
            <translate y="0.91"/>
        </transform>
        <bsdf type="null"/>
        <ref name="interior" id="fur"/>
    </shape>

    <!-- The opaque pawn itself, inside the fur. -->
    <shape type="ply">
        <string name="filename" value="meshes/pawn_fur.ply"/>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.35, 0.2, 0.1"/>
        </bsdf>
        <ref name="exterior" id="fur"/>
    </shape>

    <shape type="rectangle">
        <transform name="to_world">
            <scale value="8"/>
            <rotate x="1" angle="-90"/>
            <translate y="-0.25"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.45, 0.45, 0.42"/>
        </bsdf>
    </shape>
</scene>
