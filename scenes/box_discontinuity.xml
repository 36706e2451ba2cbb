<?xml version="1.0" encoding="utf-8"?>
<!-- Box discontinuity (paper Fig. 3): a box H with a skeleton of two joined symmetric
     segments.  Left: the closest projection (§2.1) splits space along the equidistant
     plane x = const and the perturbation, evaluated at R, shows a seam there.  Right: the
     smoothed projection (§2.2) removes it.
     mi-hypertex render scenes/box_discontinuity.xml -o out/box_discontinuity.exr -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="resx" value="480"/>
    <default name="resy" value="270"/>
    <default name="alpha" value="0.5"/>
    <default name="density" value="12"/>
    <default name="smoothing" value="0.4"/>

    <integrator type="volpath">
        <integer name="max_depth" value="8"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world">
            <lookat origin="0, 0.6, 6.5" target="0, 0, 0" up="0, 1, 0"/>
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
        <vector name="direction" value="-0.3, -0.5, -0.8"/>
        <rgb name="irradiance" value="2.5, 2.4, 2.2"/>
    </emitter>

    <texture type="noise" id="phi">
        <string name="fractal" value="turbulence"/>
        <integer name="octaves" value="4"/>
        <float name="frequency" value="3"/>
    </texture>

    <!-- left: closest projection -->
    <shape type="cube">
        <transform name="to_world">
            <scale x="1.45" y="1.725" z="0.9"/>
            <translate x="-1.6"/>
        </transform>
        <bsdf type="null"/>
        <medium type="hypertexture" name="interior">
            <shape type="cube" name="boundary">
                <transform name="to_world">
                    <scale x="0.8" y="1.0" z="0.6"/>
                    <translate x="-1.6"/>
                </transform>
            </shape>
            <string name="skeleton" value="segment -2.1 -0.45 0 -1.6 0.45 0; segment -1.6 0.45 0 -1.1 -0.45 0"/>
            <string name="projection" value="closest"/>
            <float name="smoothing" value="$smoothing"/>
            <ref name="perturbation" id="phi"/>
            <float name="alpha" value="$alpha"/>
            <string name="phi_at" value="boundary"/>
            <string name="profile" value="power"/>
            <float name="exponent" value="0.5"/>
            <float name="density" value="$density"/>
            <rgb name="albedo" value="0.85, 0.85, 0.8"/>
        </medium>
    </shape>

    <!-- right: smoothed projection -->
    <shape type="cube">
        <transform name="to_world">
            <scale x="1.45" y="1.725" z="0.9"/>
            <translate x="1.6"/>
        </transform>
        <bsdf type="null"/>
        <medium type="hypertexture" name="interior">
            <shape type="cube" name="boundary">
                <transform name="to_world">
                    <scale x="0.8" y="1.0" z="0.6"/>
                    <translate x="1.6"/>
                </transform>
            </shape>
            <string name="skeleton" value="segment 1.1 -0.45 0 1.6 0.45 0; segment 1.6 0.45 0 2.1 -0.45 0"/>
            <string name="projection" value="smooth"/>
            <float name="smoothing" value="$smoothing"/>
            <ref name="perturbation" id="phi"/>
            <float name="alpha" value="$alpha"/>
            <string name="phi_at" value="boundary"/>
            <string name="profile" value="power"/>
            <float name="exponent" value="0.5"/>
            <float name="density" value="$density"/>
            <rgb name="albedo" value="0.85, 0.85, 0.8"/>
        </medium>
    </shape>
</scene>
