"""Build the meshes of the campfire scene: scenes/meshes/flame.ply (the envelope H of a
flame: a solid of revolution with a rounded base that tapers to a point), logs.ply (three
crossed logs), stones.ply (a ring of flattened stones) and smoke.ply (an ellipsoid, the
smoke's envelope).

    python scripts/make_fire_meshes.py
"""

import os

import numpy as np
import trimesh

HERE = os.path.dirname(os.path.abspath(__file__))
MESHES = os.path.join(os.path.dirname(HERE), "scenes", "meshes")


def flame(radius=0.36, height=1.35, base=0.22, sections=48) -> trimesh.Trimesh:
    """Radius r(s), s = y/height: sqrt-rounded up to s = base, then (1 − s)^1.4 to the tip;
    y up, base at y = 0."""
    s = np.concatenate([np.linspace(0, base, 10)[:-1], np.linspace(base, 1, 30)])
    r = np.where(s < base, radius * np.sqrt(np.clip(s / base, 0, 1)),
                 radius * ((1 - s) / (1 - base)) ** 1.4)
    profile = np.stack([r, s * height], axis=1)
    profile[0, 0] = profile[-1, 0] = 0.0
    mesh = trimesh.creation.revolve(profile, sections=sections)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    return mesh


def logs() -> trimesh.Trimesh:
    """Three logs (radius 0.085, length 1.25) lying crossed under the flame."""
    parts = []
    for k, (yaw, tilt) in enumerate(((0.2, 0.18), (2.3, 0.22), (4.3, 0.16))):
        c = trimesh.creation.cylinder(radius=0.085, height=1.25, sections=20)
        # lie along x, lift the inner end onto the others (a low teepee)
        c.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
        c.apply_transform(trimesh.transformations.rotation_matrix(tilt, [0, 0, 1]))
        c.apply_translation([0.35, 0.085 + 0.06 * k, 0])
        c.apply_transform(trimesh.transformations.rotation_matrix(yaw, [0, 1, 0]))
        parts.append(c)
    return trimesh.util.concatenate(parts)


def stones(count=11, ring=0.78) -> trimesh.Trimesh:
    rng = np.random.default_rng(4)
    parts = []
    for i in range(count):
        a = 2 * np.pi * i / count + rng.uniform(-0.1, 0.1)
        s = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        s.apply_scale([0.15 + rng.uniform(0, 0.04), 0.09 + rng.uniform(0, 0.03), 0.12])
        s.apply_transform(trimesh.transformations.rotation_matrix(a, [0, 1, 0]))
        s.apply_translation([ring * np.cos(a), 0.05, -ring * np.sin(a)])
        parts.append(s)
    return trimesh.util.concatenate(parts)


def smoke() -> trimesh.Trimesh:
    """An ellipsoid (0.55, 0.8, 0.55) centred at the origin: the smoke's envelope."""
    s = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    s.apply_scale([0.55, 0.8, 0.55])
    return s


def main():
    os.makedirs(MESHES, exist_ok=True)
    for name, mesh in (("flame", flame()), ("logs", logs()), ("stones", stones()),
                       ("smoke", smoke())):
        mesh.merge_vertices()
        if name in ("flame", "smoke"):
            assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
        mesh.export(os.path.join(MESHES, f"{name}.ply"))
        lo, hi = mesh.bounds
        print(f"{name}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces, "
              f"bounds {np.round(lo, 3).tolist()} .. {np.round(hi, 3).tolist()}")


if __name__ == "__main__":
    main()
