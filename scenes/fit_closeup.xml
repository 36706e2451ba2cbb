<?xml version="1.0" encoding="utf-8"?>
<!-- A fitting benchmark scene (issue 7): a close-up, inside the silhouette, of a bumpy
     ball (unit sphere H, point skeleton, Perlin fBm at R) extracted as a
     hypertexture_surface whose diffuse reflectance is a solid noise texture.  alpha and
     the perturbation's frequency move the surface along the camera rays, so the image
     changes through the texture at the hit point: no visibility edges in view, a
     derivative that Mitsuba's prb gives in forward and reverse mode (only the vertex
     normals' term is missing, see mi_hypertex.plugins.surface_shape).
     mi-hypertex render scenes/fit_closeup.xml -o out/fit_closeup.exr -->
<scene version="3.0.0">
    <default name="spp" value="16"/>
    <default name="resx" value="64"/>
    <default name="resy" value="64"/>
    <default name="alpha" value="0.5"/>
    <default name="frequency" value="1.5"/>
    <default name="albedo_amplitude" value="1"/>
    <default name="resolution" value="32"/>

    <integrator type="prb">
        <integer name="max_depth" value="2"/>
    </integrator>

    <sensor type="orthographic">
        <transform name="to_world">
            <scale x="0.45" y="0.45"/>
            <lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <emitter type="constant"/>

    <shape type="hypertexture_surface" id="ball">
        <integer name="resolution" value="$resolution"/>
        <medium type="hypertexture" name="field">
            <shape type="sphere" name="boundary"/>
            <string name="skeleton" value="point 0 0 0"/>
            <texture type="noise" name="perturbation">
                <string name="basis" value="perlin"/>
                <string name="fractal" value="fbm"/>
                <integer name="octaves" value="2"/>
                <float name="frequency" value="$frequency"/>
                <integer name="seed" value="3"/>
            </texture>
            <float name="alpha" value="$alpha"/>
            <string name="phi_at" value="boundary"/>
        </medium>
        <bsdf type="diffuse">
            <texture type="noise" name="reflectance">
                <float name="frequency" value="3"/>
                <float name="amplitude" value="$albedo_amplitude"/>
                <boolean name="remap" value="true"/>
                <integer name="seed" value="9"/>
            </texture>
        </bsdf>
    </shape>
</scene>
