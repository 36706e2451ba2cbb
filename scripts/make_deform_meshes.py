"""Build the meshes of the deformation scenes: scenes/meshes/pawn.ply (a chess pawn of
revolution, paper Fig. 9 and 11), scenes/meshes/pawn_fur.ply (a pawn of smooth profile
whose texel skin does not fold up to a height of 0.21, for the furry pawn in the wind)
and scenes/meshes/stick.ply (a capsule, Fig. 12 right).

    python scripts/make_deform_meshes.py
"""

import os

import numpy as np
import trimesh

HERE = os.path.dirname(os.path.abspath(__file__))
MESHES = os.path.join(os.path.dirname(HERE), "scenes", "meshes")


def pawn(sections: int = 48) -> trimesh.Trimesh:
    """Profile (radius, height) from the bottom centre to the top of the head, revolved
    about the vertical axis; y up, base at y = 0, height 1.8."""
    head = [(0.32 * np.sin(a), 1.44 - 0.32 * np.cos(a)) for a in np.linspace(0.35, np.pi, 14)]
    profile = np.array([(0.0, 0.0), (0.62, 0.0), (0.62, 0.1), (0.52, 0.18), (0.42, 0.26),
                        (0.3, 0.42), (0.22, 0.7), (0.19, 0.92), (0.34, 0.98), (0.34, 1.04),
                        (0.2, 1.08), *head])
    profile[-1, 0] = 0.0
    mesh = trimesh.creation.revolve(profile, sections=sections)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    return mesh


def pawn_fur(sections: int = 48) -> trimesh.Trimesh:
    """A pawn without the collar's creases: control profile (radius, height) smoothed by
    three rounds of Chaikin corner cutting, so its concave neck curves gently enough for
    a texel skin (the fold height of the skin, the smallest concave radius, is 0.21)."""
    head = [(0.34 * np.sin(a), 1.42 - 0.34 * np.cos(a)) for a in np.linspace(1.3, np.pi, 9)]
    profile = np.array([(0.0, 0.0), (0.5, 0.0), (0.6, 0.08), (0.5, 0.2), (0.36, 0.36),
                        (0.27, 0.6), (0.22, 0.86), (0.2, 1.02), *head])
    for _ in range(3):                       # Chaikin: keep the ends, cut every corner
        a, b = profile[:-1], profile[1:]
        cuts = np.stack([0.75 * a + 0.25 * b, 0.25 * a + 0.75 * b], axis=1).reshape(-1, 2)
        profile = np.concatenate([profile[:1], cuts, profile[-1:]])
    profile[-1, 0] = 0.0
    mesh = trimesh.creation.revolve(profile, sections=sections)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    return mesh


def stick() -> trimesh.Trimesh:
    """A capsule of radius 0.18 and axis length 1.6 along y, centred at the origin."""
    mesh = trimesh.creation.capsule(height=1.6, radius=0.18, count=[24, 24])
    mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    return mesh


def main():
    os.makedirs(MESHES, exist_ok=True)
    for name, mesh in (("pawn", pawn()), ("pawn_fur", pawn_fur()), ("stick", stick())):
        mesh.merge_vertices()
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0, name
        mesh.export(os.path.join(MESHES, f"{name}.ply"))
        lo, hi = mesh.bounds
        print(f"{name}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces, "
              f"bounds {np.round(lo, 3).tolist()} .. {np.round(hi, 3).tolist()}")


if __name__ == "__main__":
    main()
