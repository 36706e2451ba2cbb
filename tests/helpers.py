"""Shared scene builders and statistics for the tests."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


def ortho_scene(medium: dict, *, res=32, spp=64, half_width=1.6, integrator="volpath",
                container=None, max_depth=64, emitter=1.0, seed_sampler="independent"):
    """An orthographic camera looking down -z at a medium in a cube container, lit by a
    constant environment: each pixel sees exp(-τ) of its straight line when albedo = 0."""
    container = container or {"type": "cube",
                              "to_world": mi.ScalarTransform4f().scale(half_width)}
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": integrator, "max_depth": max_depth},
        "sensor": {
            "type": "orthographic",
            "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0],
                                                       up=[0, 1, 0])
            @ mi.ScalarTransform4f().scale([half_width, half_width, 1]),
            "film": {"type": "hdrfilm", "width": res, "height": res,
                     "rfilter": {"type": "box"}, "pixel_format": "rgb"},
            "sampler": {"type": seed_sampler, "sample_count": spp},
        },
        "emitter": {"type": "constant", "radiance": {"type": "rgb", "value": emitter}},
        "container": {**container, "bsdf": {"type": "null"}, "interior": medium},
    })


def pixel_impact(res: int, half_width: float, sub: int = 4) -> np.ndarray:
    """Impact parameters b = sqrt(x² + y²) of sub×sub sub-pixel rays per pixel,
    shape (res, res, sub*sub), matching ``ortho_scene``'s film."""
    edges = (np.arange(res * sub) + 0.5) / (res * sub)
    x = (edges * 2 - 1) * half_width
    xx, yy = np.meshgrid(x, x[::-1])
    b = np.sqrt(xx ** 2 + yy ** 2)
    return b.reshape(res, sub, res, sub).transpose(0, 2, 1, 3).reshape(res, res, sub * sub)


def render(scene, spp=None, seed=0, params=None):
    img = mi.render(scene, params, spp=spp or 0, seed=seed)
    return np.array(img)[..., :3]


def renders(scene, n: int, spp=None):
    """n independent renders (different seeds), shape (n, H, W, 3)."""
    return np.stack([render(scene, spp, seed=i) for i in range(n)])


def z_score(a: np.ndarray, b_mean: float, a_std_err: float) -> float:
    return float((np.mean(a) - b_mean) / max(a_std_err, 1e-12))


def block_means(img: np.ndarray, block: int) -> np.ndarray:
    """Mean over block×block tiles (H, W, ...) → (H/block, W/block, ...)."""
    h, w = img.shape[:2]
    t = img[: h - h % block, : w - w % block]
    return t.reshape(h // block, block, w // block, block, *img.shape[2:]).mean(axis=(1, 3))


def sphere_medium(**kw) -> dict:
    """A hypertexture on the unit sphere with a point skeleton at its centre."""
    d = {"type": "hypertexture", "boundary": {"type": "sphere"}, "skeleton": "point 0 0 0"}
    d.update(kw)
    return d


def points(a) -> "mi.Point3f":
    a = np.asarray(a, dtype=np.float32).reshape(-1, 3)
    return mi.Point3f(*(np.ascontiguousarray(a[:, k]) for k in range(3)))


def linear_ball_depth(b, rho, density):
    """Optical depth of the linear-profile ball σt = density·(1 − r/ρ), r < ρ, along a line
    at impact parameter b:  τ = density·[h − (b²/ρ)·ln((h + ρ)/b)],  h = sqrt(ρ² − b²)."""
    b = np.asarray(b, dtype=np.float64)
    h = np.sqrt(np.maximum(rho * rho - b * b, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        log = np.where(b > 1e-12, np.log((h + rho) / np.maximum(b, 1e-300)), 0.0)
    return np.where(b < rho, density * (h - b * b / rho * log), 0.0)


def brute_force_displacement(p: np.ndarray, positions: np.ndarray,
                             displacements: np.ndarray, radius: float) -> np.ndarray:
    """Ω⁻¹(p) − p of :mod:`mi_hypertex.deform.inverse` (the kernel-weighted mean
    displacement of the particles within ``radius``) over *all* particles in numpy,
    float64: the oracle of the grid query."""
    from mi_hypertex.deform.inverse import R_FLOOR
    p = np.asarray(p, np.float64)[:, None, :]
    r = np.linalg.norm(p - np.asarray(positions, np.float64)[None], axis=-1)
    rr = np.maximum(r, R_FLOOR * radius)
    k = (np.maximum(radius - r, 0.0) / (radius * rr)) ** 2
    sw = k.sum(axis=1)
    mean = (k @ np.asarray(displacements, np.float64)) / np.where(sw > 0, sw, 1.0)[:, None]
    t = np.clip(sw * radius * radius, 0.0, 1.0)
    return mean * (t * t * (3 - 2 * t))[:, None]
