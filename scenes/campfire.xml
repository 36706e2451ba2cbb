<?xml version="1.0" encoding="utf-8"?>
<!-- Campfire (issue 16): flame tongues rising from crossed logs inside a ring of stones,
     a column of smoke above, the ground, logs and stones lit by the fire at night.
     Flame: the envelope H is a solid of revolution that narrows to a point
     (scenes/meshes/flame.ply, scripts/make_fire_meshes.py), the skeleton a segment on
     its axis, so W falls from 1 on the axis to 0 on H and the flame tapers upwards;
     Perlin turbulence at P with a negative amplitude, its frequency three times lower
     along y (turbulence stretched along the flame), tears the rim into tongues out to
     (1 + alpha)·H; linear profile.  Colour: a blackbody whose temperature ramps along W
     from t_core (~1900 K, yellow-white, near the axis) to t_tip (~800 K, deep red, at
     W = 0: the rim and the tips), luminance-normalised and scaled by brightness.
     Smoke: a second, non-emitting hypertexture above the flame (fBm, grey, scattering
     and absorbing).  The fire lights its surroundings through hypertexture_volpath's
     emission sampling.  Animated by scenes/campfire.anim.json (the noise's offset moves
     down in noise space, so the pattern rises; alpha and brightness flicker).
     mi-hypertex render scenes/campfire.xml -o out/campfire.exr -->
<scene version="3.0.0">
    <default name="spp" value="16"/>
    <default name="resx" value="160"/>
    <default name="resy" value="208"/>
    <default name="integrator" value="hypertexture_volpath"/>
    <default name="max_depth" value="3"/>
    <default name="alpha" value="0.75"/>
    <default name="density" value="12"/>
    <default name="t_core" value="1900"/>
    <default name="t_tip" value="800"/>
    <default name="brightness" value="2.5"/>
    <default name="flame_frequency" value="4"/>
    <default name="flame_frequency_y" value="1.3"/>
    <default name="flame_amplitude" value="2.5"/>
    <default name="phi_at" value="point"/>
    <default name="flame_fractal" value="fbm"/>
    <default name="flame_octaves" value="2"/>
    <default name="pw" value="0.3"/>
    <default name="profile" value="linear"/>
    <default name="smoke_density" value="4"/>
    <default name="smoke_exponent" value="2.5"/>

    <integrator type="$integrator">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="0, 2.1, 5.2" target="0, 1.8, 0" up="0, 1, 0"/>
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

    <!-- night sky -->
    <emitter type="constant">
        <rgb name="radiance" value="0.004, 0.006, 0.014"/>
    </emitter>

    <shape type="rectangle" id="ground">
        <transform name="to_world">
            <rotate x="1" angle="-90"/>
            <scale value="8"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.32, 0.27, 0.22"/>
        </bsdf>
    </shape>
    <shape type="ply" id="logs">
        <string name="filename" value="meshes/logs.ply"/>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.3, 0.17, 0.09"/>
        </bsdf>
    </shape>
    <shape type="ply" id="stones">
        <string name="filename" value="meshes/stones.ply"/>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.42, 0.4, 0.38"/>
        </bsdf>
    </shape>

    <!-- The flame's container encloses H grown by 1 + alpha about the skeleton. -->
    <shape type="cube" id="flame">
        <transform name="to_world">
            <scale x="0.75" y="1.36" z="0.75"/>
            <translate y="0.94"/>
        </transform>
        <bsdf type="null"/>
        <medium type="hypertexture_blend" name="interior">
            <float name="pw" value="$pw"/>
            <medium type="hypertexture" name="main">
                <shape type="ply" name="boundary">
                    <string name="filename" value="meshes/flame.ply"/>
                    <transform name="to_world">
                        <scale x="1" y="1" z="1"/>
                        <translate x="0" y="0" z="0"/>
                    </transform>
                </shape>
                <string name="skeleton" value="segment 0 0.1 0 0 0.55 0"/>
                <texture type="noise" name="perturbation">
                    <string name="basis" value="perlin"/>
                    <string name="fractal" value="$flame_fractal"/>
                    <integer name="octaves" value="$flame_octaves"/>
                    <vector name="frequency" x="$flame_frequency" y="$flame_frequency_y" z="$flame_frequency"/>
                    <float name="amplitude" value="$flame_amplitude"/>
                    <integer name="seed" value="3"/>
                </texture>
                <float name="alpha" value="$alpha"/>
                <string name="phi_at" value="$phi_at"/>
            </medium>
            <medium type="hypertexture" name="right">
                <shape type="ply" name="boundary">
                    <string name="filename" value="meshes/flame.ply"/>
                    <transform name="to_world">
                        <scale x="0.75" y="0.78" z="0.75"/>
                        <translate x="0.24" y="0" z="0.06"/>
                    </transform>
                </shape>
                <string name="skeleton" value="segment 0.24 0.078 0.06 0.24 0.429 0.06"/>
                <texture type="noise" name="perturbation">
                    <string name="basis" value="perlin"/>
                    <string name="fractal" value="$flame_fractal"/>
                    <integer name="octaves" value="$flame_octaves"/>
                    <vector name="frequency" x="$flame_frequency" y="$flame_frequency_y" z="$flame_frequency"/>
                    <float name="amplitude" value="$flame_amplitude"/>
                    <integer name="seed" value="5"/>
                </texture>
                <float name="alpha" value="$alpha"/>
                <string name="phi_at" value="$phi_at"/>
            </medium>
            <medium type="hypertexture" name="left">
                <shape type="ply" name="boundary">
                    <string name="filename" value="meshes/flame.ply"/>
                    <transform name="to_world">
                        <scale x="0.72" y="0.9" z="0.72"/>
                        <translate x="-0.22" y="0" z="0.1"/>
                    </transform>
                </shape>
                <string name="skeleton" value="segment -0.22 0.09 0.1 -0.22 0.495 0.1"/>
                <texture type="noise" name="perturbation">
                    <string name="basis" value="perlin"/>
                    <string name="fractal" value="$flame_fractal"/>
                    <integer name="octaves" value="$flame_octaves"/>
                    <vector name="frequency" x="$flame_frequency" y="$flame_frequency_y" z="$flame_frequency"/>
                    <float name="amplitude" value="$flame_amplitude"/>
                    <integer name="seed" value="7"/>
                </texture>
                <float name="alpha" value="$alpha"/>
                <string name="phi_at" value="$phi_at"/>
            </medium>
            <medium type="hypertexture" name="back">
                <shape type="ply" name="boundary">
                    <string name="filename" value="meshes/flame.ply"/>
                    <transform name="to_world">
                        <scale x="0.7" y="0.66" z="0.7"/>
                        <translate x="0.03" y="0" z="-0.22"/>
                    </transform>
                </shape>
                <string name="skeleton" value="segment 0.03 0.066 -0.22 0.03 0.363 -0.22"/>
                <texture type="noise" name="perturbation">
                    <string name="basis" value="perlin"/>
                    <string name="fractal" value="$flame_fractal"/>
                    <integer name="octaves" value="$flame_octaves"/>
                    <vector name="frequency" x="$flame_frequency" y="$flame_frequency_y" z="$flame_frequency"/>
                    <float name="amplitude" value="$flame_amplitude"/>
                    <integer name="seed" value="11"/>
                </texture>
                <float name="alpha" value="$alpha"/>
                <string name="phi_at" value="$phi_at"/>
            </medium>
            <string name="profile" value="$profile"/>
            <float name="exponent" value="1.6"/>
            <float name="density" value="$density"/>
            <float name="albedo" value="0.05"/>
            <float name="temperature_skeleton" value="$t_core"/>
            <float name="temperature_boundary" value="$t_tip"/>
            <float name="emission_scale" value="$brightness"/>
        </medium>
    </shape>

    <!-- Smoke above the flame: scatters and absorbs, emits nothing. -->
    <shape type="cube" id="smoke">
        <transform name="to_world">
            <scale x="0.7" y="1.01" z="0.7"/>
            <translate y="3.32"/>
        </transform>
        <bsdf type="null"/>
        <medium type="hypertexture" name="interior">
            <shape type="ply" name="boundary">
                <string name="filename" value="meshes/smoke.ply"/>
                <transform name="to_world">
                    <translate y="3.3"/>
                </transform>
            </shape>
            <string name="skeleton" value="segment 0 2.6 0 0 3.6 0"/>
            <texture type="noise" name="perturbation">
                <string name="basis" value="perlin"/>
                <string name="fractal" value="fbm"/>
                <integer name="octaves" value="4"/>
                <vector name="frequency" x="2.5" y="1.2" z="2.5"/>
                <integer name="seed" value="9"/>
            </texture>
            <float name="alpha" value="0.15"/>
            <string name="profile" value="power"/>
            <float name="exponent" value="$smoke_exponent"/>
            <float name="density" value="$smoke_density"/>
            <rgb name="albedo" value="0.55, 0.55, 0.57"/>
        </medium>
    </shape>
</scene>
