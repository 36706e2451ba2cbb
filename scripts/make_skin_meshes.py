"""Write the meshes of the texel-skin scenes into scenes/meshes/ (trimesh):

* ``torus.ply``: the torus of scenes/cotton_torus.xml (paper Fig. 6), ring radius 1,
  tube radius 0.35, 96 × 32 sections, its axis along y;
* ``ground.ply``: the open height field of scenes/skin_ground.xml, a 4 × 4 square in
  y = 0 with gentle waves (amplitude 0.1, wavelength ≈ 3), 64 × 64 quads.

    .venv/bin/python scripts/make_skin_meshes.py
"""

from pathlib import Path

import numpy as np
import trimesh

OUT = Path(__file__).resolve().parent.parent / "scenes" / "meshes"


def torus(major=1.0, minor=0.35, sections=(96, 32)) -> trimesh.Trimesh:
    t = trimesh.creation.torus(major_radius=major, minor_radius=minor,
                               major_sections=sections[0], minor_sections=sections[1])
    t.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    return t


def ground(size=2.0, n=64, amplitude=0.1) -> trimesh.Trimesh:
    """Height field y = h(x, z), faces wound so the normals point up (+y)."""
    x = np.linspace(-size, size, n + 1)
    xx, zz = np.meshgrid(x, x)
    yy = amplitude * (np.sin(2.1 * xx + 0.4) * np.cos(1.7 * zz) + 0.5 * np.sin(1.3 * zz - xx))
    v = np.stack([xx.ravel(), yy.ravel(), zz.ravel()], 1)
    i = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    f = np.concatenate([np.stack([i, i + n + 1, i + 1], 1),
                        np.stack([i + 1, i + n + 1, i + n + 2], 1)])
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.face_normals[:, 1].min() > 0
    return mesh


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    for name, mesh in (("torus", torus()), ("ground", ground())):
        mesh.export(OUT / f"{name}.ply")
        print(OUT / f"{name}.ply", len(mesh.faces), "faces")


if __name__ == "__main__":
    main()
