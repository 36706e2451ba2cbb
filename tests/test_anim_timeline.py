"""Timelines (mi_hypertex.anim.timeline): interpolation, transforms, morphs, name
resolution and the file format.  Pure numpy except the tests bound to a scene."""

from __future__ import annotations

import json

import numpy as np
import pytest

import mitsuba as mi

import mi_hypertex
from mi_hypertex.anim import Timeline, TimelineError, parse_frames, resolve
from mi_hypertex.anim.keys import (compose, decompose, interpolate, slerp,
                                   transform_matrix)

ROOT = __import__("os").path.dirname(__import__("os").path.dirname(__file__))


def track_values(keys, mode, ts):
    tl = Timeline(interpolation=mode).add("x", keys)
    return np.array([tl.values(t)["x"] for t in ts])


# ------------------------------------------------------------------ scalars, vectors
def test_linear_and_smooth_closed_forms():
    keys = [(0, 1.0), (10, 3.0), (20, -1.0)]
    u = np.linspace(0, 1, 11)
    lin = track_values(keys, "linear", 10 + 10 * u)
    np.testing.assert_allclose(lin, 3.0 + u * (-4.0), atol=1e-12)
    smooth = track_values(keys, "smooth", 10 * u)
    np.testing.assert_allclose(smooth, 1.0 + 2.0 * (3 * u ** 2 - 2 * u ** 3), atol=1e-12)
    # smoothstep stays within each pair of keys and has zero velocity at the keys
    dense = track_values(keys, "smooth", np.linspace(0, 20, 401))
    assert dense.min() >= -1.0 - 1e-12 and dense.max() <= 3.0 + 1e-12
    h = 1e-5
    for f in (0.0, 10.0, 20.0):
        left, right = track_values(keys, "smooth", [f - h, f + h])
        assert abs(right - left) / (2 * h) < 1e-3


@pytest.mark.parametrize("mode", ["linear", "smooth", "catmull_rom", "step"])
def test_endpoints_and_holding(mode):
    keys = [(2, 0.25), (5, 0.75), (9, 0.5)]
    vals = track_values(keys, mode, [-3, 2, 5, 9, 40])
    assert vals.tolist() == [0.25, 0.25, 0.75, 0.5, 0.5]     # exact at keys, held outside


def test_catmull_rom_is_c1_and_interpolates():
    keys = [(0, 0.0), (3, 2.0), (5, 1.0), (9, 4.0)]
    f = lambda ts: track_values(keys, "catmull_rom", ts)  # noqa: E731
    h = 1e-4
    for k in (3.0, 5.0):            # velocity continuous across interior keys, non-zero
        left = (f([k])[0] - f([k - h])[0]) / h
        right = (f([k + h])[0] - f([k])[0]) / h
        assert abs(left - right) < 1e-2 and abs(left) > 0.05
    # tangent at key 3 = slope between its neighbours (uneven spacing handled)
    assert abs((f([3 + h])[0] - f([3 - h])[0]) / (2 * h) - (1.0 - 0.0) / 5) < 1e-3
    # linear data is reproduced exactly
    lin = track_values([(0, 0.0), (1, 1.0), (4, 4.0)], "catmull_rom", [0.5, 2.5])
    np.testing.assert_allclose(lin, [0.5, 2.5], atol=1e-12)


def test_vectors_interpolate_per_component():
    keys = [(0, [0.0, 1.0, 2.0]), (4, [4.0, 1.0, -2.0])]
    v = track_values(keys, "linear", [1])[0]
    np.testing.assert_allclose(v, [1.0, 1.0, 1.0])
    v = track_values(keys, "smooth", [2])[0]
    np.testing.assert_allclose(v, [2.0, 1.0, 0.0])


# ------------------------------------------------------------------------ transforms
@pytest.mark.parametrize("spec", [
    {"scale": [1.0, 2.0, 0.5], "rotate": [1, 2, 3, 70], "translate": [1, -2, 3]},
    {"rotate": [0, 1, 0, 180]}, {"rotate": [1, 0.2, 0, 180]}, {"rotate": [0, 0, 1, 179.9]},
    {"scale": [-1, 1, 1], "rotate": [0, 1, 1, 30]},      # a reflection stays in S
])
def test_transform_decomposition_roundtrip(spec):
    m = transform_matrix(spec)
    t, q, s = decompose(m)
    np.testing.assert_allclose(compose(t, q, s), m, atol=1e-12)
    np.testing.assert_allclose(s, s.T, atol=1e-12)
    # a camera look-at frame (a 180° turn about an oblique axis)
    look = np.array([[-1, 0, 0, 0], [0, 0.98178, -0.190022, 1.2],
                     [0, -0.190022, -0.98178, 6.2], [0, 0, 0, 1]])
    np.testing.assert_allclose(compose(*decompose(look)), look, atol=1e-5)


def test_transform_interpolation_is_rigid_and_exact_at_keys():
    a = transform_matrix({"translate": [0, 0, 0]})
    b = transform_matrix({"rotate": [0, 1, 0, 90], "translate": [2, 0, 0], "scale": 3})
    tl = Timeline(interpolation="linear").add("m", [(0, a), (10, b)])
    np.testing.assert_array_equal(tl.values(0)["m"], a)
    np.testing.assert_array_equal(tl.values(10)["m"], b)
    mid = tl.values(5)["m"]
    expected = transform_matrix({"rotate": [0, 1, 0, 45], "translate": [1, 0, 0],
                                 "scale": 2})
    np.testing.assert_allclose(mid, expected, atol=1e-12)
    # smooth: the same path, eased (a quarter of the way at u = smoothstep⁻¹(1/4))
    tl = Timeline(interpolation="smooth").add("m", [(0, a), (10, b)])
    u = 0.5 - np.sin(np.arcsin(1 - 2 * 0.25) / 3)     # 3u² − 2u³ = 1/4
    q = tl.values(10 * u)["m"]
    np.testing.assert_allclose(q, transform_matrix({"rotate": [0, 1, 0, 22.5],
                                                    "translate": [0.5, 0, 0],
                                                    "scale": 1.5}), atol=1e-9)


def test_slerp_takes_the_short_arc():
    q0 = np.array([1.0, 0, 0, 0])
    q1 = -np.array([np.cos(0.5), np.sin(0.5), 0, 0])     # same rotation, other sign
    q = slerp(q0, q1, 0.5)
    assert abs(abs(q[0]) - np.cos(0.25)) < 1e-12


# ------------------------------------------------------------------------- files
def test_file_roundtrip_json_and_toml(tmp_path):
    spec = {"fps": 12, "frames": "0:8", "interpolation": "linear",
            "tracks": {"alpha": [[0, 0.0], [8, 1.0]],
                       "offset": {"interpolation": "smooth", "keys": [[0, [0, 0, 0]],
                                                                      [8, [1, 2, 3]]]}},
            "morphs": [{"frames": [0, 8], "from": {"density": 1}, "to": {"density": 9}}]}
    (tmp_path / "a.anim.json").write_text(json.dumps(spec))
    (tmp_path / "a.anim.toml").write_text(
        'fps = 12\nframes = "0:8"\ninterpolation = "linear"\n'
        '[tracks]\nalpha = [[0, 0.0], [8, 1.0]]\n'
        '[tracks.offset]\ninterpolation = "smooth"\nkeys = [[0, [0, 0, 0]], [8, [1, 2, 3]]]\n'
        '[[morphs]]\nframes = [0, 8]\nfrom = {density = 1}\nto = {density = 9}\n')
    for name in ("a.anim.json", "a.anim.toml"):
        tl = Timeline.from_file(tmp_path / name)
        assert tl.fps == 12 and tl.frames == range(8)
        v = tl.values(4)
        assert v["alpha"] == 0.5 and v["density"] == 5.0
        np.testing.assert_allclose(v["offset"], [0.5, 1.0, 1.5])


@pytest.mark.parametrize("spec, needle", [
    ({"tracks": {"alpha": [[0, 0], [0, 1]]}}, "same frame"),
    ({"tracks": {"alpha": [[0, 0], [1, [1, 2]]]}}, "different shapes"),
    ({"tracks": {"alpha": {"keys": [[0, 0]], "interpolation": "cubic"}}}, "interpolation"),
    ({"tracks": {"alpha": [[0, "x"]]}}, "not a number"),
    ({"trakcs": {}}, "unknown entries"),
    ({"fps": -1}, "fps"),
    ({"morphs": [{"to": {"alpha": 1}}]}, "needs 'frames'"),
    ({"morphs": [{"frames": [3, 1], "to": {"alpha": 1}}]}, "f0 < f1"),
    ({"tracks": {"m": [[0, {"rotate": [0, 0, 0, 10]}]]}}, "non-zero axis"),
])
def test_bad_timelines_are_clear_errors(spec, needle):
    with pytest.raises(TimelineError, match=needle):
        Timeline.from_dict(spec)


def test_frame_ranges():
    assert parse_frames("0:48") == range(48) and parse_frames("7") == range(7, 8)
    assert list(parse_frames("4:32:9")) == [4, 13, 22, 31]
    for bad in ("5:5", "a:b", "-1:3", "3:1", "0:4:0", "1:2:3:4"):
        with pytest.raises(TimelineError, match="frame range"):
            parse_frames(bad)


# ------------------------------------------------------------------- name resolution
KEYS = ["object_1.to_world", "object_2.to_world", "object_3.interior_medium.alpha",
        "object_3.interior_medium.perturbation.offset", "object_4.film.crop_offset",
        "object_5.bsdf.reflectance.value"]


def test_suffix_resolution():
    assert resolve(KEYS, "alpha") == "object_3.interior_medium.alpha"
    assert resolve(KEYS, "offset") == "object_3.interior_medium.perturbation.offset"
    assert resolve(KEYS, "reflectance.value") == "object_5.bsdf.reflectance.value"
    assert resolve(KEYS, "object_2.to_world") == "object_2.to_world"   # a full key
    with pytest.raises(TimelineError, match="ambiguous.*object_1.to_world.*object_2"):
        resolve(KEYS, "to_world")
    with pytest.raises(TimelineError, match="unknown parameter 'alhpa'.*alpha"):
        resolve(KEYS, "alhpa")
    with pytest.raises(TimelineError, match="unknown parameter 'pha'"):
        resolve(KEYS, "pha")       # suffixes are whole dot-separated components


class FakeParams(dict):
    """What BoundTimeline needs of mi.SceneParameters."""

    updates = 0

    def update(self):
        self.updates += 1


def test_time_keys_advance_by_themselves():
    params = FakeParams({"object_1.interior_medium.deformation.time": 0.0,
                         "object_2.shutter_open_time": 0.0, "object_3.alpha": 0.5})
    bound = Timeline(fps=10).add("alpha", [(0, 0.0), (10, 1.0)]).bind(params)
    bound.apply(5)
    assert params["object_1.interior_medium.deformation.time"] == 0.5
    assert params["object_2.shutter_open_time"] == 0.0      # not a '.time' component
    assert params["object_3.alpha"] == 0.5 and params.updates == 1
    # a track on the clock wins; advance_time=False leaves it alone
    bound = Timeline(fps=10).add("time", [(0, 3.0), (10, 4.0)]).bind(params)
    assert bound.values(5)["object_1.interior_medium.deformation.time"] == 3.5
    bound = Timeline(advance_time=False).bind(params)
    assert bound.values(5) == {}


# ------------------------------------------------------------------ bound to a scene
@pytest.fixture(scope="module")
def fur_params():
    scene = mi_hypertex.load_file(f"{ROOT}/scenes/fur_ball.xml",
                                  {"resx": "8", "resy": "8", "spp": "1"})
    return mi.traverse(scene)


def test_morph_endpoints_equal_the_two_parameter_sets(fur_params):
    start = {"alpha": 0.2, "density": 10.0, "albedo_skeleton.value": [0.1, 0.2, 0.3],
             "perturbation.offset": [0.0, 0.0, 0.0]}
    end = {"alpha": 0.8, "density": 40.0, "albedo_skeleton.value": [0.9, 0.5, 0.1],
           "perturbation.offset": [1.0, -2.0, 0.5]}
    bound = Timeline().morph(end, (2, 6), start).bind(fur_params)
    for frame, expected in ((2, start), (6, end), (0, start), (9, end)):
        bound.apply(frame)
        for name, value in expected.items():
            key = resolve(fur_params.keys(), name)
            got = np.array(fur_params[key], dtype=np.float64).ravel()
            np.testing.assert_allclose(got, np.ravel(value), rtol=1e-6, atol=1e-7)
    # halfway with smoothstep: w = 1/2 for every coefficient
    mid = bound.values(4)
    np.testing.assert_allclose(mid[resolve(fur_params.keys(), "density")], 25.0)


def test_morph_without_from_starts_at_the_scene_value(fur_params):
    key = resolve(fur_params.keys(), "gain")
    scene_value = float(fur_params[key][0])
    bound = Timeline(interpolation="linear").morph({"gain": 0.9}, (0, 4)).bind(fur_params)
    np.testing.assert_allclose(bound.values(0)[key], scene_value, rtol=1e-7)
    np.testing.assert_allclose(bound.values(2)[key], 0.5 * (scene_value + 0.9), rtol=1e-6)


def test_binding_errors(fur_params):
    with pytest.raises(TimelineError, match="ambiguous"):
        Timeline().add("to_world", [(0, np.eye(4))]).bind(fur_params)
    with pytest.raises(TimelineError, match="shape"):
        Timeline().add("alpha", [(0, [1.0, 2.0])]).bind(fur_params)
    with pytest.raises(TimelineError, match="both name"):
        Timeline().add("alpha", [(0, 0.1)]).add("interior_medium.alpha",
                                                 [(0, 0.2)]).bind(fur_params)


SIDE_FILES = sorted(__import__("glob").glob(f"{ROOT}/scenes/*.anim.*"))


@pytest.mark.parametrize("path", SIDE_FILES, ids=[p.split("/")[-1] for p in SIDE_FILES])
def test_shipped_timelines_bind_to_their_scenes(path):
    from mi_hypertex.anim import side_file
    scene_path = path.split(".anim.")[0] + ".xml"
    assert side_file(scene_path) == path
    defaults = {"resx": "8", "resy": "8", "spp": "1"}
    if 'name="resolution"' in open(scene_path).read():
        defaults["resolution"] = "24"          # a coarse mesh for hypertexture_surface
    scene = mi_hypertex.load_file(scene_path, defaults)
    tl = Timeline.from_file(path)
    assert tl.frames is not None and len(tl.frames) > 1
    bound = tl.bind(mi.traverse(scene))
    for frame in (tl.frames[0], tl.frames[len(tl.frames) // 2], tl.frames[-1]):
        bound.apply(frame)                     # the plugins validate every value
