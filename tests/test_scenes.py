"""Every shipped scene loads through the XML workflow (defaults, -D overrides, the
clipping check) and renders a finite image that shows its hypertexture (see
:func:`test_scene_renders` for the oracles)."""

import glob
import os
import warnings

import mitsuba as mi
import numpy as np
import pytest

import mi_hypertex

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENES = sorted(glob.glob(os.path.join(ROOT, "scenes", "*.xml")))


def _primary_rays(scene, w, h):
    sensor = scene.sensors()[0]
    x, y = np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h)
    pos = mi.Point2f(x.ravel().astype(np.float32), y.ravel().astype(np.float32))
    rays, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5))
    return rays


def _sees_ours(scene, w, h) -> float:
    """Fraction of pixels whose primary ray reaches one of our media's bounds or hits
    one of our surfaces."""
    rays = _primary_rays(scene, w, h)
    seen = np.zeros(w * h, bool)
    for shape in scene.shapes():
        m = shape.interior_medium()
        if m is not None and hasattr(m, "field"):
            hit, mint, maxt = m.intersect_aabb(rays)
            seen |= np.array(hit) & (np.array(maxt) > np.maximum(np.array(mint), 0.0))
    si = scene.ray_intersect(rays)
    ours = [s for s in scene.shapes() if hasattr(s, "field")]
    if ours:
        hit_shape = si.shape
        for s in ours:
            seen |= np.array(si.is_valid() & (hit_shape == mi.ShapePtr(s)))
    return float(seen.mean())


@pytest.mark.parametrize("path", SCENES, ids=[os.path.basename(p) for p in SCENES])
def test_scene_renders(path):
    """Oracles: the image is finite and positive; the camera sees the hypertexture; and
    where the scene has hypertexture media, setting their density to 0 (vacuum) changes
    the image by more than 3 × the noise (the largest block difference between two
    independent renders of the vacuum scene), so the medium is really in the picture."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", mi_hypertex.scene.ClippedMediumWarning)
        scene = mi_hypertex.load_file(path, {"resx": "16", "resy": "12", "spp": "2"})
    media = [s.interior_medium() for s in scene.shapes()
             if s.interior_medium() is not None]
    ours = any(hasattr(m, "field") for m in media) or any(
        hasattr(s, "field") for s in scene.shapes())
    assert ours, "a gallery scene shows a hypertexture (medium or surface)"
    img = np.array(mi.render(scene, seed=0))
    assert img.shape[:2] == (12, 16)
    assert np.all(np.isfinite(img)) and img.max() > 0
    assert _sees_ours(scene, 16, 12) > 0.05, "the camera does not see the hypertexture"

    params = mi.traverse(scene)
    keys = [k for k in params.keys() if k.endswith("interior_medium.density")]
    if not keys:
        return                                      # surfaces only: seen above
    def mean_of(seed0):
        # 8 renders: with 2 the teapot's margin was seed luck (effect 0.24–0.30 against
        # 3 × noise 0.14–0.32 over three seed bases, on main and on a changed sampler
        # stream alike); with 8, 0.23–0.25 against 0.11–0.13
        return np.mean([np.array(mi.render(scene, seed=seed0 + i))[..., :3]
                        for i in range(8)], axis=0)
    on = mean_of(100)
    saved = {k: float(params[k][0]) for k in keys}
    for k in keys:
        params[k] = 0.0
    params.update()
    off_a, off_b = mean_of(200), mean_of(300)       # independent seeds
    for k, v in saved.items():
        params[k] = v
    params.update()
    def blocks(x):
        return x[:12, :16].reshape(3, 4, 4, 4, 3).mean(axis=(1, 3))
    noise = np.abs(blocks(off_a) - blocks(off_b)).max()
    effect = np.abs(blocks(on) - blocks(off_a)).max()
    assert effect > 3 * noise + 1e-6, (effect, noise)


def test_default_scene_is_the_fur_ball():
    # the README's first command renders scenes/fur_ball.xml
    readme = open(os.path.join(ROOT, "README.md"), encoding="utf-8").read()
    assert "mi-hypertex render scenes/fur_ball.xml" in readme


def test_surfaces_sharing_a_bsdf_are_not_merged(tmp_path):
    # Mitsuba's parser merges meshes with one BSDF into a plain Mesh; load_file keeps ours.
    surface = ('<shape type="hypertexture_surface"><integer name="resolution" value="16"/>'
               '<ref id="m"/><medium type="hypertexture" name="field">'
               '<shape type="sphere" name="boundary"><point name="center" x="{x}" y="0" z="0"/>'
               '</shape><string name="skeleton" value="point {x} 0 0"/></medium></shape>')
    path = tmp_path / "two.xml"
    path.write_text('<scene version="3.0.0"><bsdf type="diffuse" id="m"/>'
                    + surface.format(x=0) + surface.format(x=3) + "</scene>")
    shapes = mi_hypertex.load_file(str(path)).shapes()
    assert len(shapes) == 2 and all(hasattr(s, "field") for s in shapes)


def test_several_mesh_boundaries_load_in_parallel_with_plain_mitsuba():
    """Plain ``mi.load_file`` builds plugins on loader threads at once: the campfire's
    five mesh boundaries each check their skeleton by ray casts at load.  Run
    concurrently, those checks reported a tongue's skeleton outside its boundary in 3 of
    3 fresh processes; serialized, the scene loads.  A fresh process, since the first
    load of a process is the one that raced."""
    import subprocess
    import sys
    code = ("import mitsuba as mi; mi.set_variant('llvm_ad_rgb'); import mi_hypertex; "
            f"mi.load_file({os.path.join(ROOT, 'scenes', 'campfire.xml')!r}, "
            "resx='8', resy='8', spp='1'); print('loaded')")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0 and "loaded" in p.stdout, p.stderr[-2000:]
