"""Every shipped scene with a medium defaults to hypertexture_volpath (measured fastest:
benchmarks/RESULTS.md, bench_fire.py part 'defaults') and `-D integrator=...` overrides
it."""

import glob
import os
import re

import mitsuba as mi
import pytest

import mi_hypertex

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: Measured exceptions (bench_fire.py 'defaults'): the two dense hard boxes render faster
#: with Mitsuba's volpath (a majorant grid of a hard, full box saves no steps).
VOLPATH_FASTER = {"box_discontinuity.xml"}
#: Scenes with a participating medium (a shape's interior; surfaces nest theirs as a field)
MEDIUM_SCENES = sorted(p for p in glob.glob(os.path.join(ROOT, "scenes", "*.xml"))
                       if 'name="interior"' in open(p, encoding="utf-8").read())


def test_there_are_medium_scenes():
    names = {os.path.basename(p) for p in MEDIUM_SCENES}
    assert {"fur_ball.xml", "campfire.xml", "fireball.xml"} <= names


@pytest.mark.parametrize("path", MEDIUM_SCENES, ids=[os.path.basename(p)
                                                     for p in MEDIUM_SCENES])
def test_medium_scene_defaults_to_our_integrator(path):
    text = open(path, encoding="utf-8").read()
    default = re.search(r'<default name="integrator" value="([^"]+)"/>', text)
    fastest = "volpath" if os.path.basename(path) in VOLPATH_FASTER else \
        "hypertexture_volpath"
    assert default and default.group(1) == fastest
    assert re.findall(r'<integrator type="([^"]+)"', text) == ["$integrator"]


def test_integrator_define_overrides_the_default():
    path = os.path.join(ROOT, "scenes", "fur_ball.xml")
    small = {"resx": "8", "resy": "8", "spp": "1"}
    ours = mi_hypertex.load_file(path, small)
    theirs = mi_hypertex.load_file(path, {**small, "integrator": "volpath"})
    assert type(ours.integrator()).__name__ == "HypertextureVolpath"
    assert "Volumetric" in str(theirs.integrator())      # Mitsuba's volpath (C++)
