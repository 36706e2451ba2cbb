<?xml version="1.0" encoding="utf-8"?>
<!-- Moss on open ground: a texel skin (projection="skin") on an open mesh, the wavy
     4 x 4 height field scenes/meshes/ground.ply (made by scripts/make_skin_meshes.py).
     No skeleton and no closedness: H itself is the projection primitive, H' is H
     offset by span along its vertex normals.  Cellular noise evaluated at R
     (phi_at="boundary") is constant along each normal line, so its feature points grow
     into tufts of up to (1 + alpha)·span above a soft moss layer of depth span; linear
     profile, albedo ramp from dark green at H to yellow-green tips.  The ground mesh is
     also the soil, inside the medium (its exterior is the same medium).
     mi-hypertex render scenes/skin_ground.xml -o out/skin_ground.exr -->
<scene version="3.0.0">
    <default name="spp" value="24"/>
    <default name="resx" value="256"/>
    <default name="resy" value="160"/>
    <default name="span" value="0.1"/>
    <default name="alpha" value="1.0"/>
    <default name="density" value="40"/>
    <default name="frequency" value="10"/>
    <default name="max_depth" value="6"/>

    <default name="integrator" value="hypertexture_volpath"/>

    <integrator type="$integrator">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="0, 3.4, 5.4" target="0, -0.2, 0" up="0, 1, 0"/>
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
        <rgb name="radiance" value="0.30, 0.34, 0.42"/>
    </emitter>
    <emitter type="directional">
        <vector name="direction" value="-0.45, -0.8, -0.4"/>
        <rgb name="irradiance" value="3.2, 3.0, 2.6"/>
    </emitter>

    <medium type="hypertexture" id="moss">
        <shape type="ply" name="boundary">
            <string name="filename" value="meshes/ground.ply"/>
        </shape>
        <string name="projection" value="skin"/>
        <float name="span" value="$span"/>
        <texture type="noise" name="perturbation">
            <string name="basis" value="worley"/>
            <string name="fractal" value="none"/>
            <float name="frequency" value="$frequency"/>
            <float name="amplitude" value="2.0"/>
            <integer name="seed" value="11"/>
        </texture>
        <float name="alpha" value="$alpha"/>
        <string name="phi_at" value="boundary"/>
        <string name="profile" value="linear"/>
        <float name="density" value="$density"/>
        <rgb name="albedo_skeleton" value="0.10, 0.22, 0.04"/>
        <rgb name="albedo_boundary" value="0.55, 0.75, 0.20"/>
    </medium>

    <!-- The container encloses H grown by (1 + alpha)·span along the normals. -->
    <shape type="cube">
        <transform name="to_world">
            <scale x="2.05" y="0.45" z="2.05"/>
        </transform>
        <bsdf type="null"/>
        <ref name="interior" id="moss"/>
    </shape>

    <!-- The soil: the same open mesh, opaque, inside the moss. -->
    <shape type="ply">
        <string name="filename" value="meshes/ground.ply"/>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.25, 0.17, 0.10"/>
        </bsdf>
        <ref name="exterior" id="moss"/>
    </shape>
</scene>
