"""Every invalid input of the medium gets a clear error naming the parameter."""

import mitsuba as mi
import pytest

from helpers import sphere_medium


def load(**kw):
    return mi.load_dict(sphere_medium(**kw))


CASES = [
    (dict(skeleton=None), "'skeleton' is required"),
    (dict(boundary=None), "'boundary' is required"),
    (dict(boundary={"type": "cylinder"}), "does not enclose a volume"),
    (dict(boundary={"type": "rectangle"}), "does not enclose a volume"),
    (dict(skeleton="point 2 0 0"), "not strictly inside"),
    (dict(skeleton="segment 0 0 0 0 0 1.5"), "not strictly inside"),
    (dict(skeleton="point 0 0"), "'point' needs 3 numbers"),
    (dict(skeleton="blob 0 0 0"), "unknown primitive"),
    (dict(skeleton="missing_file.obj"), "no such OBJ file"),
    (dict(skeleton="skel.txt"), "unknown primitive"),
    (dict(projection="nearest"), "'projection' must be one of"),
    (dict(projection="smooth", smoothing=0.0), "'smoothing' must be a positive"),
    (dict(alpha=1.5), "'alpha' must be a number in [0, 1]"),
    (dict(alpha=-0.1), "'alpha' must be a number in [0, 1]"),
    (dict(phi_at="center"), "'phi_at' must be one of"),
    (dict(profile="smoothstep"), "'profile' must be one of"),
    (dict(profile="power", exponent=0.0), "'exponent' must be a positive"),
    (dict(density=-1.0), "'density' must be a finite number >= 0"),
    (dict(albedo=0.5, albedo_skeleton=0.2, albedo_boundary=0.1), "either 'albedo'"),
    (dict(albedo_skeleton=0.2), "needs both"),
    (dict(perturbation={"type": "diffuse"}), "'perturbation' must be a nested texture"),
    (dict(alfa=0.5), "alfa"),   # misspelt parameter: Mitsuba's unreferenced-property error
]


@pytest.mark.parametrize("kw, message", CASES, ids=[m for _, m in CASES])
def test_invalid_input(kw, message):
    kw = {k: v for k, v in kw.items()}
    d = sphere_medium()
    d.update(kw)
    d = {k: v for k, v in d.items() if v is not None}
    with pytest.raises(Exception) as info:
        mi.load_dict(d)
    assert message in str(info.value)
    if "alfa" not in message:
        assert "hypertexture" in str(info.value)


def test_open_mesh_boundary(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    mesh = trimesh.creation.icosphere(subdivisions=2)
    mesh.update_faces(mesh.faces[:, 0] > -1)
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[:-5], process=False)
    path = tmp_path / "open.ply"
    mesh.export(path)
    with pytest.raises(Exception, match="not watertight"):
        load(boundary={"type": "ply", "filename": str(path)})


def test_obj_skeleton_file(tmp_path):
    path = tmp_path / "skel.obj"
    path.write_text("v 0 0 0\nv 0.3 0 0\nv 0 0.3 0\nl 1 2 3\np 1\nf -3 -2 -1\n")
    medium = load(skeleton=str(path))
    skel = medium.field.skeleton
    assert (len(skel.points), len(skel.segments), len(skel.triangles)) == (1, 2, 1)
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nl 1 5\n")
    with pytest.raises(Exception, match="out of range"):
        load(skeleton=str(bad))
