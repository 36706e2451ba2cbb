<?xml version="1.0" encoding="utf-8"?>
<!-- Teapot with holes (paper Fig. 10 bottom): the metallic Utah teapot bombed with holes.
     H is the closed teapot (scenes/meshes/teapot.ply) with its skeleton along the axis,
     spout and handle (scenes/meshes/teapot_skeleton.obj).  Phi is a thresholded squared
     turbulence of cellular noise at P: one octave of n = 2 F1 - 1, Phi =
     clamp(A (2 n^2 - 1)).  With A = 1.5 it is -1 (sigma = 1 + alpha, the outer shell)
     wherever F1 > 0.3 cell, i.e. almost everywhere, and +1 within 0.04 cell of a feature point,
     so every feature point near the shell digs a round pit down towards H.
     A hard hypertexture: the W = 0 surface as a mesh (hypertexture_surface) with a gold
     roughconductor, rendered by Mitsuba's path integrator.
     mi-hypertex render scenes/teapot_holes.xml -o out/teapot_holes.exr -->
<scene version="3.0.0">
    <default name="spp" value="32"/>
    <default name="resx" value="384"/>
    <default name="resy" value="256"/>
    <default name="alpha" value="0.25"/>
    <default name="frequency" value="5"/>
    <default name="amplitude" value="1.5"/>
    <default name="resolution" value="256"/>
    <default name="material" value="Au"/>

    <integrator type="path">
        <integer name="max_depth" value="6"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="36"/>
        <transform name="to_world">
            <lookat origin="1.2, 3.0, 7.0" target="0.1, 0.75, 0" up="0, 1, 0"/>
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
        <rgb name="radiance" value="0.3, 0.32, 0.36"/>
    </emitter>
    <emitter type="directional">
        <vector name="direction" value="-0.5, -0.8, -0.35"/>
        <rgb name="irradiance" value="3.0, 2.85, 2.6"/>
    </emitter>

    <shape type="hypertexture_surface">
        <integer name="resolution" value="$resolution"/>
        <medium type="hypertexture" name="field">
            <shape type="ply" name="boundary">
                <string name="filename" value="meshes/teapot.ply"/>
            </shape>
            <string name="skeleton" value="meshes/teapot_skeleton.obj"/>
            <texture type="noise" name="perturbation">
                <string name="basis" value="worley"/>
                <string name="fractal" value="squared_turbulence"/>
                <integer name="octaves" value="1"/>
                <float name="frequency" value="$frequency"/>
                <float name="amplitude" value="$amplitude"/>
                <integer name="seed" value="5"/>
            </texture>
            <float name="alpha" value="$alpha"/>
            <string name="phi_at" value="point"/>
        </medium>
        <bsdf type="roughconductor">
            <string name="material" value="$material"/>
            <float name="alpha" value="0.12"/>
        </bsdf>
    </shape>

    <shape type="rectangle">
        <transform name="to_world">
            <scale value="10"/>
            <rotate x="1" angle="-90"/>
            <translate y="-0.05"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.4, 0.42, 0.45"/>
        </bsdf>
    </shape>
</scene>
