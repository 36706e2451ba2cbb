"""Volume export (``mi_hypertex.export``): Mitsuba ``.vol`` + ``heterogeneous`` XML and
OpenVDB, each checked by a reader that is not the writer.

* ``.vol``: parsed here with numpy from Mitsuba's documented layout ('VOL' 3, int32
  encoding 1 = float32, int32 nx ny nz channels, 6 float32 bbox, float32 data with x
  fastest and channels interleaved), then loaded by Mitsuba's own ``gridvolume`` and
  rendered by its ``heterogeneous`` medium through the written XML fragment.
* ``.vdb``: written by xuvdb, read by tinyvdb (an independent C implementation of the
  OpenVDB format, cross-validated by its authors against libopenvdb).

The oracle is the closed form of an unperturbed sphere with a point skeleton at its
centre c, radius ρ: W = 1 − |p − c|/ρ, σt = density·clamp(W, 0, 1) (linear profile).
"""

import xml.etree.ElementTree as ET

import mitsuba as mi
import numpy as np
import pytest

from helpers import renders, block_means
from mi_hypertex.bake import bake_volume, heterogeneous_dict
from mi_hypertex.export import ExportError, export_volume, vol_paths

C, RHO, DENSITY = np.array([0.3, -0.2, 0.1]), 0.8, 3.0


def _sphere(**kw):
    to_world = mi.ScalarTransform4f().translate(C.tolist()) @ mi.ScalarTransform4f().scale(RHO)
    d = {"type": "hypertexture", "boundary": {"type": "sphere", "to_world": to_world},
         "skeleton": "point " + " ".join(map(str, C)), "profile": "linear",
         "density": DENSITY, "albedo": {"type": "rgb", "value": [0.8, 0.5, 0.2]}}
    d.update(kw)
    return mi.load_dict(d)


def _closed_w(p):
    return 1.0 - np.linalg.norm(p - C, axis=-1) / RHO


def _read_vol(path):
    raw = open(path, "rb").read()
    assert raw[:3] == b"VOL" and raw[3] == 3
    encoding, nx, ny, nz, ch = np.frombuffer(raw[4:24], "<i4")
    assert encoding == 1
    bbox = np.frombuffer(raw[24:48], "<f4")
    data = np.frombuffer(raw[48:], "<f4")
    assert data.size == nx * ny * nz * ch
    return (nx, ny, nz), bbox, data.reshape(nz, ny, nx, ch)


def _centres(lo, h, res):
    nx, ny, nz = res
    k, j, i = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    return lo + (np.stack([i, j, k], -1) + 0.5) * h


def test_vol_files_hold_the_field_at_voxel_centres(tmp_path):
    medium = _sphere()
    baked = bake_volume(medium, (9, 7, 5))                # non-cubic voxels
    files = export_volume(baked, tmp_path / "ball.vol")
    paths = vol_paths(tmp_path / "ball.vol")
    assert files == [paths["sigma_t"], paths["albedo"], paths["xml"]]
    assert not paths["radiance"].exists()                  # no emission, no radiance grid
    lo = C - RHO
    res, bbox, sigma = _read_vol(paths["sigma_t"])
    assert res == (9, 7, 5) and sigma.shape[-1] == 1
    assert np.allclose(bbox, np.concatenate([lo, C + RHO]), atol=1e-5)
    centres = _centres(lo, 2 * RHO / np.array(res), res)
    assert np.allclose(sigma[..., 0], np.clip(_closed_w(centres), 0, 1), atol=2e-5)
    assert (sigma == 0).sum() > 20 and sigma.max() > 0.5
    res_a, _, albedo = _read_vol(paths["albedo"])
    assert res_a == res and np.allclose(albedo, [0.8, 0.5, 0.2], atol=1e-6)

    frag = ET.parse(paths["xml"]).getroot()
    med = frag.find("medium")
    assert med.get("type") == "heterogeneous"
    assert float(med.find("float[@name='scale']").get("value")) == pytest.approx(DENSITY)
    names = {v.get("name"): v.find("string[@name='filename']").get("value")
             for v in med.findall("volume")}
    assert names == {"sigma_t": "ball.vol", "albedo": "ball_albedo.vol"}
    # Mitsuba's gridvolume, built from the fragment's <volume> element (file and
    # to_world), returns the closed form at the world voxel centres
    vol_xml = ET.tostring(med.find("volume[@name='sigma_t']"), encoding="unicode")
    vol_xml = vol_xml.replace('value="ball.vol"', f'value="{paths["sigma_t"]}"')
    vol = mi.load_string(vol_xml.replace("<volume ", '<volume version="3.0.0" ', 1))
    pick = centres[[0, 2, 4], [1, 3, 6], [2, 4, 8]]
    got = np.array(vol.eval_1(_interaction(pick)))
    assert np.allclose(got, np.clip(_closed_w(pick), 0, 1), atol=1e-5), got
    assert got.max() > 0.3                                 # not all outside


def _interaction(p):
    import drjit as dr
    it = dr.zeros(mi.Interaction3f, len(p))
    it.p = mi.Point3f(*(np.ascontiguousarray(p[:, k], np.float32) for k in range(3)))
    return it


def _ortho(shape, res=16, spp=128, half_width=1.3):
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "volpath", "max_depth": 16},
        "sensor": {"type": "orthographic",
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0],
                                                              up=[0, 1, 0])
                   @ mi.ScalarTransform4f().scale([half_width, half_width, 1]),
                   "film": {"type": "hdrfilm", "width": res, "height": res,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "emitter": {"type": "constant"},
        "box": shape})


def test_written_vol_renders_like_the_procedural_medium(tmp_path):
    # The files and the fragment, loaded by Mitsuba's heterogeneous, against our medium.
    # Bias of the 48-voxel bake: trilinear interpolation of the linear W is exact but
    # within one voxel (h = 1.6/48) of the kinks at r = 0 and r = ρ, changing a chord's
    # optical depth by about density·h² ≈ 3e-3: ~0.1 % of a pixel, far below the
    # standard errors (~1e-3 per 4×4 block).  A density wrong by 5 % moves the image
    # mean by ~10 standard errors: the z-tests have teeth.
    medium = _sphere()
    export_volume(medium, tmp_path / "ball.vol", resolution=48)
    fragment = mi.load_file(str(vol_paths(tmp_path / "ball.vol")["xml"]))
    baked = _ortho(fragment.shapes()[0])
    procedural = _ortho({"type": "sphere", "to_world": mi.ScalarTransform4f().translate(C.tolist())
                         @ mi.ScalarTransform4f().scale(RHO + 0.05),
                         "bsdf": {"type": "null"}, "interior": medium})
    a, b = renders(procedural, 8), renders(baked, 8)
    ga, gb = a.mean(-1), b.mean(-1)
    va, vb = ga.var(0, ddof=1), gb.var(0, ddof=1)
    ma, mb = block_means(ga.mean(0), 4), block_means(gb.mean(0), 4)
    se = np.sqrt((block_means(va, 4) + block_means(vb, 4)) / (8 * 16) + 1e-10)
    assert np.max(np.abs(ma - mb) / se) < 4.5
    z = (ga.mean() - gb.mean()) / np.sqrt((va.mean() + vb.mean()) / (8 * va.size))
    assert abs(z) < 4.5, z
    assert mb.min() < 0.8 * mb.max()                       # the medium is visible


def test_emissive_medium_vol_fragment_loads(tmp_path):
    # Mitsuba 3.9's heterogeneous has no emission: the radiance grid is written (Le at
    # the voxel centres) but kept out of the fragment, which must load.
    baked = bake_volume(_sphere(emission={"type": "rgb", "value": [2.0, 1.0, 0.5]}), 8)
    files = export_volume(baked, tmp_path / "hot.vol")
    paths = vol_paths(tmp_path / "hot.vol")
    assert paths["radiance"] in files
    _, _, le = _read_vol(paths["radiance"])
    assert np.allclose(le, [2.0, 1.0, 0.5], atol=1e-6)
    text = paths["xml"].read_text()
    assert "hot_radiance.vol" in text and 'name="radiance"' not in text
    scene = mi.load_file(str(paths["xml"]))
    assert scene.shapes()[0].interior_medium().class_name() == "HeterogeneousMedium"
    assert "radiance" not in mi.load_dict(heterogeneous_dict(baked)).__repr__().lower()


@pytest.fixture(scope="module")
def tinyvdb():
    return pytest.importorskip("tinyvdb")


def _sparse(grid):
    sp = grid.to_sparse()
    coords = np.frombuffer(sp["coords"], np.int32).reshape(-1, 3)
    return coords, np.frombuffer(sp["values"], np.float32)


def test_vdb_grids_transform_and_sparse_values(tmp_path, tinyvdb):
    pytest.importorskip("xuvdb")
    medium = _sphere(temperature_skeleton=3000.0, temperature_boundary=1000.0,
                     emission_scale=2.0)
    baked = bake_volume(medium, 20)                       # cubic voxels, h = 1.6/20
    path = export_volume(baked, tmp_path / "ball.vdb")[0]
    h = 2 * RHO / 20
    with tinyvdb.open(str(path)) as f:
        f.read_grids()
        grids = {f.grid(i).name: f.grid(i) for i in range(f.grid_count)}
        assert set(grids) == {"density", "color", "emission", "flame", "temperature"}
        for name, g in grids.items():
            t = g.transform
            assert t["type"] == "scale_translate"
            assert np.allclose(t["voxel_size"], h)
            # index (0, 0, 0) is the centre of the first voxel
            assert np.allclose(t["translation"], C - RHO + h / 2, atol=1e-6)
            assert g.metadata["class"] == "fog volume"
            assert g.type_name == ("Tree_vec3s_5_4_3" if name in ("color", "emission")
                                   else "Tree_float_5_4_3")
        # density: active exactly where σt > 0, σt in inverse scene units
        ijk, v = _sparse(grids["density"])
        world = C - RHO + h / 2 + ijk * h
        w = _closed_w(world)
        assert len(v) > 100 and np.all(w > -1e-6)
        assert np.allclose(v, DENSITY * np.clip(w, 0, 1), atol=1e-4)
        every = _centres(C - RHO, h, (20, 20, 20)).reshape(-1, 3)
        inside = {tuple(x) for x in np.argwhere(_closed_w(every.reshape(20, 20, 20, 3)) > 1e-5)[:, ::-1]}
        got = {tuple(x) for x in ijk}
        assert inside <= got and len(got - inside) <= 8     # float rounding at r = ρ only
        # temperature: the ramp 1000 K (W ≤ 0) .. 3000 K (W ≥ 1), same topology
        ijk_t, t = _sparse(grids["temperature"])
        assert np.array_equal(ijk_t, ijk)
        assert np.allclose(t, 1000 + 2000 * np.clip(w, 0, 1), rtol=1e-4)
        _, flame = _sparse(grids["flame"])
        # a luminance-normalised blackbody times emission_scale: luminance 2 everywhere
        assert np.allclose(flame, 2.0, rtol=0.05)


SYSTEM_PYTHON = "/usr/bin/python3"


def _libopenvdb_available() -> bool:
    import subprocess
    try:
        return subprocess.run([SYSTEM_PYTHON, "-c", "import pyopenvdb"], capture_output=True,
                              timeout=60).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@pytest.mark.skipif(not _libopenvdb_available(),
                    reason="Debian's python3-openvdb (the OpenVDB library) is not installed")
def test_vdb_read_by_the_openvdb_library(tmp_path):
    # The OpenVDB library itself (Debian's python3-openvdb, run by the system's Python):
    # grid names, classes, value types, transform, active voxels and values.
    import json
    import subprocess
    pytest.importorskip("xuvdb")
    baked = bake_volume(_sphere(emission={"type": "rgb", "value": [2.0, 1.0, 0.5]}), 16)
    path = export_volume(baked, tmp_path / "ball.vdb")[0]
    h = 2 * RHO / 16
    code = (
        "import json, sys, pyopenvdb as vdb\n"
        "grids, meta = vdb.readAll(sys.argv[1])\n"
        "out = {}\n"
        "for g in grids:\n"
        "    acc = g.getConstAccessor()\n"
        "    on = [list(ijk) for ijk in ((8, 8, 8), (8, 8, 15), (0, 0, 0))]\n"
        "    out[g.name] = dict(cls=str(g.gridClass), type=g.valueTypeName,\n"
        "        active=g.activeVoxelCount(), origin=list(g.transform.indexToWorld((0, 0, 0))),\n"
        "        voxel=list(g.transform.voxelSize()),\n"
        "        values=[[acc.getValue(tuple(c)), acc.isValueOn(tuple(c))] for c in on])\n"
        "print(json.dumps(out))\n")
    r = subprocess.run([SYSTEM_PYTHON, "-c", code, str(path)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    grids = json.loads(r.stdout)
    assert set(grids) == {"density", "color", "emission", "flame"}
    inside = int((np.clip(_closed_w(_centres(C - RHO, h, (16, 16, 16))), 0, 1) > 0).sum())
    for name, g in grids.items():
        assert g["cls"] == "fog volume" or "FOG" in g["cls"].upper()
        assert g["type"] == ("vec3s" if name in ("color", "emission") else "float")
        assert np.allclose(g["origin"], C - RHO + h / 2) and np.allclose(g["voxel"], h)
        assert abs(g["active"] - inside) <= 8               # sparse: σt > 0 only
        assert g["values"][2][1] is False                   # a corner voxel: inactive
    centre = C - RHO + h / 2 + 8 * h                        # index (8, 8, 8)
    value, on = grids["density"]["values"][0]
    assert on and value == pytest.approx(DENSITY * max(0.0, _closed_w(centre)), abs=1e-4)
    assert np.allclose(grids["color"]["values"][0][0], [0.8, 0.5, 0.2], atol=1e-6)
    assert np.allclose(grids["emission"]["values"][0][0], [2.0, 1.0, 0.5], atol=1e-6)


def test_export_refuses_unknown_suffix(tmp_path):
    with pytest.raises(ExportError, match=r"\.vol or \.vdb"):
        export_volume(_sphere(), tmp_path / "x.nvdb")
    assert not list(tmp_path.iterdir())


# -- mi-hypertex bake ----------------------------------------------------------------------
BAKE_SCENE = """<scene version="3.0.0">
  <default name="density" value="3"/>
  <shape type="sphere" id="a_box">
    <bsdf type="null"/>
    <medium type="hypertexture" name="interior" id="fog">
      <shape type="sphere" name="boundary"/>
      <string name="skeleton" value="point 0 0 0"/>
      <float name="density" value="$density"/>
    </medium>
  </shape>
  SECOND
</scene>
"""
SECOND = """<shape type="sphere" id="b_box">
    <transform name="to_world"><translate x="4" y="0" z="0"/></transform>
    <bsdf type="null"/>
    <medium type="hypertexture" name="interior" id="mist">
      <shape type="sphere" name="boundary">
        <transform name="to_world"><translate x="4" y="0" z="0"/></transform>
      </shape>
      <string name="skeleton" value="point 4 0 0"/>
    </medium>
  </shape>"""


def _cli(capsys, *argv):
    from mi_hypertex.cli import main
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_bake_vol_medium_choice_and_errors(tmp_path, capsys):
    one = tmp_path / "one.xml"
    one.write_text(BAKE_SCENE.replace("SECOND", ""))
    code, out, err = _cli(capsys, "bake", one, "-o", tmp_path / "b.vol", "--res", "10")
    assert code == 0, err
    res, bbox, sigma = _read_vol(tmp_path / "b.vol")
    assert res == (10, 10, 10) and np.allclose(bbox, [-1, -1, -1, 1, 1, 1], atol=1e-5)
    centres = _centres(np.array([-1.0] * 3), 0.2, res)
    assert np.allclose(sigma[..., 0], np.clip(1 - np.linalg.norm(centres, axis=-1), 0, 1),
                       atol=2e-5)
    assert (tmp_path / "b_medium.xml").exists() and "b.vol" in out

    two = tmp_path / "two.xml"
    two.write_text(BAKE_SCENE.replace("SECOND", SECOND))
    code, _, err = _cli(capsys, "bake", two, "-o", tmp_path / "c.vol", "--res", "8")
    assert code == 2 and "--medium" in err and "'fog'" in err and "'mist'" in err
    code, _, err = _cli(capsys, "bake", two, "-o", tmp_path / "c.vol", "--res", "8",
                        "--medium", "mist")
    assert code == 0, err
    _, bbox, _ = _read_vol(tmp_path / "c.vol")
    assert np.allclose(bbox, [3, -1, -1, 5, 1, 1], atol=1e-5)
    code, _, err = _cli(capsys, "bake", two, "-o", tmp_path / "c.vol", "--medium", "nope")
    assert code == 2 and "'nope'" in err
    code, _, err = _cli(capsys, "bake", one, "-o", tmp_path / "c.nvdb")
    assert code == 2 and ".vol or .vdb" in err
    code, _, err = _cli(capsys, "bake", one, "-o", tmp_path / "c.vol", "--time", "1")
    assert code == 2 and "no 'time' parameter" in err
    # -D reaches the scene: the fragment's scale is the new density
    code, _, err = _cli(capsys, "bake", one, "-o", tmp_path / "d.vol", "--res", "10",
                        "-D", "density=5")
    assert code == 0, err
    frag = ET.parse(tmp_path / "d_medium.xml").getroot()
    assert float(frag.find("medium/float[@name='scale']").get("value")) == 5.0


def test_cli_bake_time_moves_a_deformed_medium(tmp_path, capsys):
    grids = []
    for t in ("0", "0.7"):
        out = tmp_path / f"t{t}.vol"
        code, _, err = _cli(capsys, "bake", "ball_fluttering", "-o", out, "--res", "10",
                            "--time", t)
        assert code == 0, err
        grids.append(_read_vol(out)[2])
    assert grids[0].shape == grids[1].shape and np.abs(grids[0] - grids[1]).max() > 0.05


def test_cli_bake_vdb(tmp_path, capsys, tinyvdb):
    pytest.importorskip("xuvdb")
    one = tmp_path / "one.xml"
    one.write_text(BAKE_SCENE.replace("SECOND", ""))
    code, _, err = _cli(capsys, "bake", one, "-o", tmp_path / "b.vdb", "--res", "8")
    assert code == 0, err
    with tinyvdb.open(str(tmp_path / "b.vdb")) as f:
        f.read_grids()
        assert {f.grid(i).name for i in range(f.grid_count)} == {"density", "color"}
