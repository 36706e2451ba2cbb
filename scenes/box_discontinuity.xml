<?xml version="1.0" encoding="utf-8"?>
<!-- Box discontinuity (paper Fig. 3): a box H with a skeleton of two joined symmetric
     segments, the box reaching further to the right than to the left of the joint.
     Left: the closest projection (§2.1) splits space on the equidistant plane through
     the joint; the rays from the two mirrored projections G1, G2 leave H at different
     distances, so W jumps there and the surface shows a step.  Right: the smoothed
     projection (§2.2) is continuous.
     mi-hypertex render scenes/box_discontinuity.xml -o out/box_discontinuity.exr -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="resx" value="480"/>
    <default name="resy" value="270"/>
    <default name="alpha" value="0.7"/>
    <default name="density" value="60"/>
    <default name="profile" value="hard"/>
    <default name="phi_at" value="point"/>
    <default name="smoothing" value="0.4"/>

    <default name="integrator" value="volpath"/>

    <integrator type="$integrator">
        <integer name="max_depth" value="8"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world">
            <lookat origin="0, 3.0, 10" target="0, -0.3, 0" up="0, 1, 0"/>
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
        <vector name="direction" value="-0.4, -0.6, -0.7"/>
        <rgb name="irradiance" value="2.6, 2.5, 2.3"/>
    </emitter>

    <texture type="noise" id="phi">
        <string name="fractal" value="fbm"/>
        <integer name="octaves" value="3"/>
        <float name="frequency" value="1.2"/>
    </texture>

    <!-- left: closest projection -->
    <shape type="cube">
        <transform name="to_world">
            <scale value="2.07, 2.12, 1.04"/>
            <translate value="-1.605, -0.255, 0"/>
        </transform>
        <bsdf type="null"/>
        <medium type="hypertexture" name="interior">
            <shape type="cube" name="boundary">
                <transform name="to_world">
                    <scale value="1, 1.05, 0.6"/>
                    <translate value="-1.85, -0.15, 0"/>
                </transform>
            </shape>
            <string name="skeleton" value="segment -2.7 -0.45 0 -2.2 0.45 0; segment -2.2 0.45 0 -1.7 -0.45 0"/>
            <string name="projection" value="closest"/>
            <float name="smoothing" value="$smoothing"/>
            <ref name="perturbation" id="phi"/>
            <float name="alpha" value="$alpha"/>
            <string name="phi_at" value="$phi_at"/>
            <string name="profile" value="$profile"/>
            <float name="exponent" value="0.5"/>
            <float name="density" value="$density"/>
            <rgb name="albedo" value="0.8, 0.78, 0.72"/>
        </medium>
    </shape>

    <!-- right: smoothed projection -->
    <shape type="cube">
        <transform name="to_world">
            <scale value="2.07, 2.12, 1.04"/>
            <translate value="2.795, -0.255, 0"/>
        </transform>
        <bsdf type="null"/>
        <medium type="hypertexture" name="interior">
            <shape type="cube" name="boundary">
                <transform name="to_world">
                    <scale value="1, 1.05, 0.6"/>
                    <translate value="2.55, -0.15, 0"/>
                </transform>
            </shape>
            <string name="skeleton" value="segment 1.7 -0.45 0 2.2 0.45 0; segment 2.2 0.45 0 2.7 -0.45 0"/>
            <string name="projection" value="smooth"/>
            <float name="smoothing" value="$smoothing"/>
            <ref name="perturbation" id="phi"/>
            <float name="alpha" value="$alpha"/>
            <string name="phi_at" value="$phi_at"/>
            <string name="profile" value="$profile"/>
            <float name="exponent" value="0.5"/>
            <float name="density" value="$density"/>
            <rgb name="albedo" value="0.8, 0.78, 0.72"/>
        </medium>
    </shape>
</scene>
