<?xml version="1.0" encoding="utf-8"?>
<!-- Blended rocks (paper §2.3, Fig. 7): three overlapping cubes (polyhedra H with a point
     skeleton each), perturbed by turbulence at P like scenes/rock.xml.  Left to right:
     the unblended reference (three separate hypertexture_surface meshes), then the
     hypertexture_blend of the same three objects with pw = 0.2, 0.5 and 1.0: the
     creases between the objects fill in and the objects shrink as pw grows.
     (Each shape has its own slightly different colour: Mitsuba merges meshes sharing a
     material, which would merge the groups into one plain mesh.)
     Every group is a hard hypertexture, the W = 0 surface as a mesh, rendered by path.
     mi-hypertex render scenes/blend_rocks.xml -o out/blend_rocks.exr -->
<scene version="3.0.0">
    <default name="spp" value="32"/>
    <default name="resx" value="480"/>
    <default name="resy" value="160"/>
    <default name="pw_a" value="0.2"/>
    <default name="pw_b" value="0.5"/>
    <default name="pw_c" value="1.0"/>
    <default name="alpha" value="0.3"/>
    <default name="frequency" value="3"/>
    <default name="resolution" value="48"/>

    <integrator type="path">
        <integer name="max_depth" value="6"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="66"/>
        <transform name="to_world">
            <lookat origin="0, 3.4, 8.4" target="0, 0.0, 0" up="0, 1, 0"/>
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
        <vector name="direction" value="-0.5, -0.8, -0.4"/>
        <rgb name="irradiance" value="3.2, 3.0, 2.7"/>
    </emitter>
    <!-- unblended reference: the three perturbed polyhedra as separate meshes -->
    <shape type="hypertexture_surface">
        <integer name="resolution" value="$resolution"/>
        <medium type="hypertexture" name="field">
            <shape type="cube" name="boundary">
                <transform name="to_world">
                    <scale value="0.5, 0.42, 0.45"/>
                    <rotate value="0, 1, 0" angle="30"/>
                    <translate value="-4.62, -0.05, 0.05"/>
                </transform>
            </shape>
            <string name="skeleton" value="point -4.62 -0.05 0.05"/>
            <texture type="noise" name="perturbation">
                <string name="fractal" value="turbulence"/>
                <integer name="octaves" value="4"/>
                <float name="frequency" value="$frequency"/>
                <float name="amplitude" value="1.3"/>
                <integer name="seed" value="7"/>
            </texture>
            <float name="alpha" value="$alpha"/>
        </medium>
        <bsdf type="principled">
            <rgb name="base_color" value="0.32, 0.27, 0.22"/>
            <float name="roughness" value="0.85"/>
        </bsdf>
    </shape>
    <shape type="hypertexture_surface">
        <integer name="resolution" value="$resolution"/>
        <medium type="hypertexture" name="field">
            <shape type="cube" name="boundary">
                <transform name="to_world">
                    <scale value="0.42, 0.5, 0.4"/>
                    <rotate value="1, 0, 1" angle="35"/>
                    <translate value="-3.80, 0.02, -0.10"/>
                </transform>
            </shape>
            <string name="skeleton" value="point -3.80 0.02 -0.10"/>
            <texture type="noise" name="perturbation">
                <string name="fractal" value="turbulence"/>
                <integer name="octaves" value="4"/>
                <float name="frequency" value="$frequency"/>
                <float name="amplitude" value="1.3"/>
                <integer name="seed" value="7"/>
            </texture>
            <float name="alpha" value="$alpha"/>
        </medium>
        <bsdf type="principled">
            <rgb name="base_color" value="0.31, 0.27, 0.23"/>
            <float name="roughness" value="0.85"/>
        </bsdf>
    </shape>
    <shape type="hypertexture_surface">
        <integer name="resolution" value="$resolution"/>
        <medium type="hypertexture" name="field">
            <shape type="cube" name="boundary">
                <transform name="to_world">
                    <scale value="0.38, 0.36, 0.4"/>
                    <rotate value="1, 1, 0" angle="50"/>
                    <translate value="-4.18, 0.40, 0.12"/>
                </transform>
            </shape>
            <string name="skeleton" value="point -4.18 0.40 0.12"/>
            <texture type="noise" name="perturbation">
                <string name="fractal" value="turbulence"/>
                <integer name="octaves" value="4"/>
                <float name="frequency" value="$frequency"/>
                <float name="amplitude" value="1.3"/>
                <integer name="seed" value="7"/>
            </texture>
            <float name="alpha" value="$alpha"/>
        </medium>
        <bsdf type="principled">
            <rgb name="base_color" value="0.33, 0.27, 0.21"/>
            <float name="roughness" value="0.85"/>
        </bsdf>
    </shape>
    <!-- blended with pw = $pw_a -->
    <shape type="hypertexture_surface">
        <integer name="resolution" value="$resolution"/>
        <medium type="hypertexture_blend" name="field">
            <float name="pw" value="$pw_a"/>
            <medium type="hypertexture" name="rock0">
                <shape type="cube" name="boundary">
                    <transform name="to_world">
                        <scale value="0.5, 0.42, 0.45"/>
                        <rotate value="0, 1, 0" angle="30"/>
                        <translate value="-1.82, -0.05, 0.05"/>
                    </transform>
                </shape>
                <string name="skeleton" value="point -1.82 -0.05 0.05"/>
                <texture type="noise" name="perturbation">
                    <string name="fractal" value="turbulence"/>
                    <integer name="octaves" value="4"/>
                    <float name="frequency" value="$frequency"/>
                    <float name="amplitude" value="1.3"/>
                    <integer name="seed" value="7"/>
                </texture>
                <float name="alpha" value="$alpha"/>
            </medium>
            <medium type="hypertexture" name="rock1">
                <shape type="cube" name="boundary">
                    <transform name="to_world">
                        <scale value="0.42, 0.5, 0.4"/>
                        <rotate value="1, 0, 1" angle="35"/>
                        <translate value="-1.00, 0.02, -0.10"/>
                    </transform>
                </shape>
                <string name="skeleton" value="point -1.00 0.02 -0.10"/>
                <texture type="noise" name="perturbation">
                    <string name="fractal" value="turbulence"/>
                    <integer name="octaves" value="4"/>
                    <float name="frequency" value="$frequency"/>
                    <float name="amplitude" value="1.3"/>
                    <integer name="seed" value="7"/>
                </texture>
                <float name="alpha" value="$alpha"/>
            </medium>
            <medium type="hypertexture" name="rock2">
                <shape type="cube" name="boundary">
                    <transform name="to_world">
                        <scale value="0.38, 0.36, 0.4"/>
                        <rotate value="1, 1, 0" angle="50"/>
                        <translate value="-1.38, 0.40, 0.12"/>
                    </transform>
                </shape>
                <string name="skeleton" value="point -1.38 0.40 0.12"/>
                <texture type="noise" name="perturbation">
                    <string name="fractal" value="turbulence"/>
                    <integer name="octaves" value="4"/>
                    <float name="frequency" value="$frequency"/>
                    <float name="amplitude" value="1.3"/>
                    <integer name="seed" value="7"/>
                </texture>
                <float name="alpha" value="$alpha"/>
            </medium>
        </medium>
        <bsdf type="principled">
            <rgb name="base_color" value="0.32, 0.26, 0.22"/>
            <float name="roughness" value="0.85"/>
        </bsdf>
    </shape>
    <!-- blended with pw = $pw_b -->
    <shape type="hypertexture_surface">
        <integer name="resolution" value="$resolution"/>
        <medium type="hypertexture_blend" name="field">
            <float name="pw" value="$pw_b"/>
            <medium type="hypertexture" name="rock0">
                <shape type="cube" name="boundary">
                    <transform name="to_world">
                        <scale value="0.5, 0.42, 0.45"/>
                        <rotate value="0, 1, 0" angle="30"/>
                        <translate value="0.98, -0.05, 0.05"/>
                    </transform>
                </shape>
                <string name="skeleton" value="point 0.98 -0.05 0.05"/>
                <texture type="noise" name="perturbation">
                    <string name="fractal" value="turbulence"/>
                    <integer name="octaves" value="4"/>
                    <float name="frequency" value="$frequency"/>
                    <float name="amplitude" value="1.3"/>
                    <integer name="seed" value="7"/>
                </texture>
                <float name="alpha" value="$alpha"/>
            </medium>
            <medium type="hypertexture" name="rock1">
                <shape type="cube" name="boundary">
                    <transform name="to_world">
                        <scale value="0.42, 0.5, 0.4"/>
                        <rotate value="1, 0, 1" angle="35"/>
                        <translate value="1.80, 0.02, -0.10"/>
                    </transform>
                </shape>
                <string name="skeleton" value="point 1.80 0.02 -0.10"/>
                <texture type="noise" name="perturbation">
                    <string name="fractal" value="turbulence"/>
                    <integer name="octaves" value="4"/>
                    <float name="frequency" value="$frequency"/>
                    <float name="amplitude" value="1.3"/>
                    <integer name="seed" value="7"/>
                </texture>
                <float name="alpha" value="$alpha"/>
            </medium>
            <medium type="hypertexture" name="rock2">
                <shape type="cube" name="boundary">
                    <transform name="to_world">
                        <scale value="0.38, 0.36, 0.4"/>
                        <rotate value="1, 1, 0" angle="50"/>
                        <translate value="1.42, 0.40, 0.12"/>
                    </transform>
                </shape>
                <string name="skeleton" value="point 1.42 0.40 0.12"/>
                <texture type="noise" name="perturbation">
                    <string name="fractal" value="turbulence"/>
                    <integer name="octaves" value="4"/>
                    <float name="frequency" value="$frequency"/>
                    <float name="amplitude" value="1.3"/>
                    <integer name="seed" value="7"/>
                </texture>
                <float name="alpha" value="$alpha"/>
            </medium>
        </medium>
        <bsdf type="principled">
            <rgb name="base_color" value="0.30, 0.27, 0.22"/>
            <float name="roughness" value="0.85"/>
        </bsdf>
    </shape>
    <!-- blended with pw = $pw_c -->
    <shape type="hypertexture_surface">
        <integer name="resolution" value="$resolution"/>
        <medium type="hypertexture_blend" name="field">
            <float name="pw" value="$pw_c"/>
            <medium type="hypertexture" name="rock0">
                <shape type="cube" name="boundary">
                    <transform name="to_world">
                        <scale value="0.5, 0.42, 0.45"/>
                        <rotate value="0, 1, 0" angle="30"/>
                        <translate value="3.78, -0.05, 0.05"/>
                    </transform>
                </shape>
                <string name="skeleton" value="point 3.78 -0.05 0.05"/>
                <texture type="noise" name="perturbation">
                    <string name="fractal" value="turbulence"/>
                    <integer name="octaves" value="4"/>
                    <float name="frequency" value="$frequency"/>
                    <float name="amplitude" value="1.3"/>
                    <integer name="seed" value="7"/>
                </texture>
                <float name="alpha" value="$alpha"/>
            </medium>
            <medium type="hypertexture" name="rock1">
                <shape type="cube" name="boundary">
                    <transform name="to_world">
                        <scale value="0.42, 0.5, 0.4"/>
                        <rotate value="1, 0, 1" angle="35"/>
                        <translate value="4.60, 0.02, -0.10"/>
                    </transform>
                </shape>
                <string name="skeleton" value="point 4.60 0.02 -0.10"/>
                <texture type="noise" name="perturbation">
                    <string name="fractal" value="turbulence"/>
                    <integer name="octaves" value="4"/>
                    <float name="frequency" value="$frequency"/>
                    <float name="amplitude" value="1.3"/>
                    <integer name="seed" value="7"/>
                </texture>
                <float name="alpha" value="$alpha"/>
            </medium>
            <medium type="hypertexture" name="rock2">
                <shape type="cube" name="boundary">
                    <transform name="to_world">
                        <scale value="0.38, 0.36, 0.4"/>
                        <rotate value="1, 1, 0" angle="50"/>
                        <translate value="4.22, 0.40, 0.12"/>
                    </transform>
                </shape>
                <string name="skeleton" value="point 4.22 0.40 0.12"/>
                <texture type="noise" name="perturbation">
                    <string name="fractal" value="turbulence"/>
                    <integer name="octaves" value="4"/>
                    <float name="frequency" value="$frequency"/>
                    <float name="amplitude" value="1.3"/>
                    <integer name="seed" value="7"/>
                </texture>
                <float name="alpha" value="$alpha"/>
            </medium>
        </medium>
        <bsdf type="principled">
            <rgb name="base_color" value="0.32, 0.28, 0.22"/>
            <float name="roughness" value="0.85"/>
        </bsdf>
    </shape>

    <shape type="rectangle">
        <transform name="to_world">
            <scale value="12"/>
            <rotate x="1" angle="-90"/>
            <translate y="-0.75"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.5, 0.48, 0.44"/>
        </bsdf>
    </shape>
</scene>
