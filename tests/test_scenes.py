"""Every shipped scene loads through the XML workflow (defaults, -D overrides, the
clipping check) and renders a finite image."""

import glob
import os
import warnings

import mitsuba as mi
import numpy as np
import pytest

import mi_hypertex

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENES = sorted(glob.glob(os.path.join(ROOT, "scenes", "*.xml")))


@pytest.mark.parametrize("path", SCENES, ids=[os.path.basename(p) for p in SCENES])
def test_scene_renders(path):
    with warnings.catch_warnings():
        warnings.simplefilter("error", mi_hypertex.scene.ClippedMediumWarning)
        scene = mi_hypertex.load_file(path, {"resx": "16", "resy": "12", "spp": "2"})
    media = [s.interior_medium() for s in scene.shapes()
             if s.interior_medium() is not None]
    ours = any(hasattr(m, "field") for m in media) or any(
        hasattr(s, "field") for s in scene.shapes())
    assert ours, "a gallery scene shows a hypertexture (medium or surface)"
    img = np.array(mi.render(scene))
    assert img.shape[:2] == (12, 16)
    assert np.all(np.isfinite(img)) and img.max() > 0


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
