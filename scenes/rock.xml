<?xml version="1.0" encoding="utf-8"?>
<!-- Eroded rock: a stretched, tilted cube as H with a segment skeleton along its long
     axis, perturbed by turbulence evaluated at P (phi_at="point") with a large alpha, so
     the shell between H and (1 + alpha) H is carved into ridges and eroded gullies
     (paper §2.1, the solid-noise case of Fig. 1 right applied to a hard surface).
     A hard hypertexture: the W = 0 surface as a mesh (hypertexture_surface) with a
     grey-brown principled BSDF, rendered by Mitsuba's path integrator.
     mi-hypertex render scenes/rock.xml -o out/rock.exr -->
<scene version="3.0.0">
    <default name="spp" value="32"/>
    <default name="resx" value="320"/>
    <default name="resy" value="256"/>
    <default name="alpha" value="0.5"/>
    <default name="frequency" value="2.2"/>
    <default name="amplitude" value="1.3"/>
    <default name="resolution" value="160"/>

    <integrator type="path">
        <integer name="max_depth" value="6"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="36"/>
        <transform name="to_world">
            <lookat origin="0.8, 2.2, 6.2" target="0, 0.1, 0" up="0, 1, 0"/>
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
        <rgb name="radiance" value="0.25, 0.27, 0.32"/>
    </emitter>
    <emitter type="directional">
        <vector name="direction" value="-0.6, -0.7, -0.3"/>
        <rgb name="irradiance" value="3.2, 3.0, 2.7"/>
    </emitter>

    <shape type="hypertexture_surface">
        <integer name="resolution" value="$resolution"/>
        <medium type="hypertexture" name="field">
            <shape type="cube" name="boundary">
                <transform name="to_world">
                    <scale value="0.85, 0.5, 0.6"/>
                    <rotate y="1" angle="25"/>
                    <rotate z="1" angle="8"/>
                </transform>
            </shape>
            <string name="skeleton" value="segment -0.35 -0.04 0.15 0.35 0.06 -0.15"/>
            <texture type="noise" name="perturbation">
                <string name="basis" value="perlin"/>
                <string name="fractal" value="turbulence"/>
                <integer name="octaves" value="5"/>
                <float name="frequency" value="$frequency"/>
                <float name="amplitude" value="$amplitude"/>
                <integer name="seed" value="21"/>
            </texture>
            <float name="alpha" value="$alpha"/>
            <string name="phi_at" value="point"/>
        </medium>
        <bsdf type="principled">
            <rgb name="base_color" value="0.30, 0.25, 0.20"/>
            <float name="roughness" value="0.85"/>
        </bsdf>
    </shape>

    <shape type="rectangle">
        <transform name="to_world">
            <scale value="10"/>
            <rotate x="1" angle="-90"/>
            <translate y="-0.7"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.5, 0.48, 0.44"/>
        </bsdf>
    </shape>
</scene>
