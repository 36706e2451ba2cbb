<?xml version="1.0" encoding="utf-8"?>
<!-- Teapot morph (paper Fig. 10 bottom, §4.1): a ground-like surface morphing into the
     metallic teapot bombed with holes, by linear interpolation of the model's
     coefficients (scenes/teapot_morph.anim.json).  The field is teapot_holes.xml's
     (closed teapot H, skeleton along axis, spout and handle, squared turbulence of
     cellular noise at P), as a hard surface (hypertexture_surface, re-extracted when a
     field parameter changes).  At the start (these defaults) the amplitude is low, so
     Phi = A (2 n^2 - 1) varies gently and the shell between H and (1 + alpha) H is a
     field of round cobbles, shaded by an earthy diffuse BSDF; at the end A = 1.5
     thresholds Phi into a smooth shell with round pits and the blendbsdf weight has
     moved to gold.
     mi-hypertex render scenes/teapot_morph.xml -o out/teapot_morph.exr
     mi-hypertex animate scenes/teapot_morph.xml -o out/teapot_morph -->
<scene version="3.0.0">
    <default name="spp" value="32"/>
    <default name="resx" value="384"/>
    <default name="resy" value="256"/>
    <default name="alpha" value="0.4"/>
    <default name="frequency" value="8"/>
    <default name="amplitude" value="0.45"/>
    <default name="metal" value="0"/>
    <default name="resolution" value="160"/>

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

    <shape type="hypertexture_surface" id="teapot">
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
        <!-- weight 0: the ground's diffuse earth, 1: rough gold -->
        <bsdf type="blendbsdf">
            <float name="weight" value="$metal"/>
            <bsdf type="diffuse">
                <rgb name="reflectance" value="0.32, 0.22, 0.13"/>
            </bsdf>
            <bsdf type="roughconductor">
                <string name="material" value="Au"/>
                <float name="alpha" value="0.12"/>
            </bsdf>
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
