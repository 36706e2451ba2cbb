"""`mi-hypertex animate` and mi_hypertex.anim.frames: files per frame, stats.json with
Dr.Jit's kernel history (no compilation after the first frame), resumable runs,
deterministic per-frame seeds.  The fur ball at 16×16, 2 spp."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import drjit as dr
import mitsuba as mi

import mi_hypertex  # noqa: F401
from helpers import fresh_rng
from mi_hypertex.anim import FrameJob, FrameRenderer, KernelCounter, Timeline, frame_seed
from mi_hypertex.cli import main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FUR = os.path.join(ROOT, "scenes", "fur_ball.xml")

TIMELINE = {"fps": 8, "interpolation": "linear",
            "tracks": {"perturbation.offset": [[0, [0, 0, 0]], [3, [0.6, 0.3, 0]]],
                       "alpha": {"interpolation": "smooth", "keys": [[0, 0.6], [3, 0.9]]},
                       "albedo_boundary.value": [[0, [0.9, 0.8, 0.5]], [3, [0.5, 0.6, 0.9]]]}}


def fresh(timeline: dict) -> dict:
    """The timeline with end values never used before: a value baked into a kernel as a
    literal would then show up as a compilation instead of hiding in Dr.Jit's disk cache."""
    t = json.loads(json.dumps(timeline))
    jitter = float(fresh_rng().uniform(0, 0.05))
    t["tracks"]["alpha"]["keys"][-1][1] -= jitter
    t["tracks"]["perturbation.offset"][-1][1][2] = jitter
    return t


@pytest.fixture
def timeline_file(tmp_path):
    path = tmp_path / "fur.anim.json"
    path.write_text(json.dumps(fresh(TIMELINE)))
    return path


def animate(capsys, *argv):
    code = main(["animate", *map(str, argv), "--res", "16x16", "--spp", "2", "-q"])
    out, err = capsys.readouterr()
    return code, out, err


def test_animate_writes_frames_stats_and_video(tmp_path, timeline_file, capsys):
    out = tmp_path / "out"
    code, stdout, err = animate(capsys, FUR, "--frames", "0:4", "--timeline", timeline_file,
                                "-o", out)
    assert code == 0, err
    for i in range(4):
        assert (out / f"frame_{i:04d}.exr").is_file() and (out / f"frame_{i:04d}.png").is_file()
    assert not list(out.glob("*.tmp.*"))
    videos = list(out.glob("fur_ball.mp4")) + list(out.glob("fur_ball.gif"))
    assert videos and videos[0].stat().st_size > 0
    import imageio.v3 as iio
    stats = json.loads((out / "stats.json").read_text())
    frames = stats["frames"]
    assert [e["frame"] for e in frames] == [0, 1, 2, 3]
    for e in frames:
        assert e["seconds"] > 0 and isinstance(e["kernels_compiled"], int)
    # frames 2…N reuse frame 1's kernels: zero compilations, shown by the kernel history
    assert all(e["kernels_compiled"] == 0 for e in frames[1:]), frames
    assert all(e["kernels_launched"] > 0 for e in frames)
    assert "0 after" in stdout
    # the timeline drove the scene: the outer albedo turns from warm (R > B) to blue
    tint = [float(np.mean(img[..., 2] - img[..., 0])) for img in
            (iio.imread(out / f"frame_{i:04d}.png").astype(float) for i in (0, 3))]
    assert tint[0] < -3 and tint[1] > 3, tint


def test_animate_resumes(tmp_path, timeline_file, capsys):
    out = tmp_path / "out"
    assert animate(capsys, FUR, "--frames", "0:2", "--timeline", timeline_file, "-o", out,
                   "--no-video")[0] == 0
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("frame_*")}
    first = json.loads((out / "stats.json").read_text())["frames"]
    code, stdout, err = animate(capsys, FUR, "--frames", "0:3", "--timeline", timeline_file,
                                "-o", out, "--no-video")
    assert code == 0, err
    assert "2 frame(s) already" in err and "1 frame(s) rendered, 2 skipped" in stdout
    assert all(out.joinpath(n).stat().st_mtime_ns == t for n, t in before.items())
    stats = json.loads((out / "stats.json").read_text())["frames"]
    assert [e["frame"] for e in stats] == [0, 1, 2] and stats[:2] == first
    # an interrupted frame (EXR missing) is rendered again
    (out / "frame_0001.exr").unlink()
    code, stdout, _ = animate(capsys, FUR, "--frames", "0:3", "--timeline", timeline_file,
                              "-o", out, "--no-video")
    assert code == 0 and "1 frame(s) rendered, 2 skipped" in stdout
    assert (out / "frame_0001.exr").is_file()


@pytest.mark.parametrize("argv, needle", [
    (["--frames", "3:1"], "frame range"),
    (["--frames", "0:2", "--timeline", "missing.json"], "not found"),
    (["--frames", "0:2", "--fps", "0"], "frame rate"),
    ([], "give --frames"),
])
def test_animate_argument_errors(tmp_path, capsys, argv, needle):
    if "--timeline" not in argv:
        argv = argv + ["--timeline", "none"]
    code, _, err = animate(capsys, FUR, *argv, "-o", tmp_path / "o")
    assert code == 2 and "error:" in err and needle in err and "Traceback" not in err, err


def test_animate_timeline_errors_name_the_parameter(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"tracks": {"alhpa": [[0, 0.5]]}}))
    code, _, err = animate(capsys, FUR, "--frames", "0:1", "--timeline", bad, "-o", tmp_path)
    assert code == 2 and "'alhpa'" in err and "alpha" in err and "Traceback" not in err
    bad.write_text(json.dumps({"tracks": {"to_world": [[0, np.eye(4).tolist()]]}}))
    code, _, err = animate(capsys, FUR, "--frames", "0:1", "--timeline", bad, "-o", tmp_path)
    assert code == 2 and "ambiguous" in err and "to_world" in err


def test_kernel_counter_sees_a_compilation():
    # the oracle of the zero-compilation claim must be able to fail: a fresh literal is
    # a new kernel, the same computation on an opaque value is not
    x = dr.arange(mi.Float, 64)
    with KernelCounter() as k:
        dr.eval(x * float(fresh_rng().uniform(1, 2)) + 0.123456)
    assert k.compiled >= 1
    a = dr.opaque(mi.Float, 1.5)
    dr.eval(x * a + 0.654321)
    with KernelCounter() as k:
        dr.eval(x * dr.opaque(mi.Float, 2.5) + 0.654321)
    assert k.compiled == 0 and k.launched >= 1


def test_frames_are_deterministic_and_seeds_differ():
    tl = Timeline.from_dict(TIMELINE)
    job = FrameJob(scene=FUR, timeline=tl, spp=2, res=(16, 16), seed=7)
    r = FrameRenderer(job)
    a, ea = r.render(2)
    r.render(0)
    b, eb = r.render(2)                 # same frame again, after another frame
    assert ea["seed"] == eb["seed"] == frame_seed(7, 2)
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    # another seed: same parameters, different samples → a noise-sized difference
    other = FrameRenderer(FrameJob(scene=FUR, timeline=tl, spp=2, res=(16, 16), seed=8))
    c, _ = other.render(2)
    assert np.abs(a - c).mean() > 100 * max(np.abs(a - b).mean(), 1e-9)
    assert len({frame_seed(0, f) for f in range(1000)}) == 1000


def test_camera_transform_track_does_not_recompile(tmp_path):
    # a 4×4 transform keyframed on the sensor (given an id: unnamed objects get a new
    # 'object_<address>' key at every load): frames after the first compile nothing
    xml = tmp_path / "fur.xml"
    xml.write_text(open(FUR).read().replace('<sensor type="perspective">',
                                            '<sensor type="perspective" id="camera">'))
    scene = mi_hypertex.load_file(str(xml), {"resx": "8", "resy": "8", "spp": "1"})
    start = np.array(mi.traverse(scene)["camera.to_world"].matrix)[..., 0]
    end = start.copy()
    end[:3, 3] += [0.8, 0.0, -0.2 - fresh_rng().uniform(0, 0.1)]   # fresh values
    job = FrameJob(scene=str(xml), spp=1, res=(8, 8),
                   timeline=Timeline().add("camera.to_world", [(0, start), (4, end)]))
    r = FrameRenderer(job)
    compiled = [r.render(f)[1]["kernels_compiled"] for f in range(4)]
    assert compiled[1:] == [0, 0, 0], compiled
    m = np.array(r.params["camera.to_world"].matrix)[..., 0]   # frame 3: weight at 3/4
    w = 3 * 0.75 ** 2 - 2 * 0.75 ** 3
    np.testing.assert_allclose(m[:3, 3], (1 - w) * start[:3, 3] + w * end[:3, 3], rtol=1e-5)
    np.testing.assert_allclose(m[:3, :3], start[:3, :3], atol=1e-6)


def test_without_ray_the_frames_render_here(tmp_path, timeline_file, capsys, monkeypatch):
    from mi_hypertex.anim import farm
    monkeypatch.setattr(farm, "ray_available", lambda: False)
    code, stdout, err = animate(capsys, FUR, "--frames", "0:2", "--timeline", timeline_file,
                                "--ray", "auto", "-o", tmp_path / "o", "--no-video")
    assert code == 0, err
    assert "Ray is not installed" in err and "rendering the frames here" in err
    assert "2 frame(s) rendered" in stdout


def test_animate_error_in_a_real_process_has_no_traceback(tmp_path):
    # `python -m mi_hypertex.cli`: the error a sub-command raises is one main()
    # catches (not a second copy of its class in __main__)
    import subprocess
    import sys
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"tracks": {"nope": [[0, 1.0]]}}))
    env = dict(os.environ, MI_HYPERTEX_VARIANT=mi.variant())
    p = subprocess.run([sys.executable, "-m", "mi_hypertex.cli", "animate", FUR, "--frames",
                        "0:1", "--timeline", str(bad), "--res", "8x8", "-o", str(tmp_path)],
                       capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().startswith("mi-hypertex: error: timeline: unknown parameter 'nope'")
    assert "Traceback" not in p.stderr


def test_animation_frames_keep_every_film_channel(tmp_path, capsys):
    # an rgba film and the aov integrator: each frame's EXR holds alpha and the AOVs
    # (read by OpenEXR, not by mi.Bitmap that wrote them); the PNG stays RGB
    from helpers import AOV_SCENE, exr_channels
    scene = tmp_path / "aov.xml"
    scene.write_text(AOV_SCENE)
    out = tmp_path / "out"
    code, _, err = animate(capsys, scene, "--frames", "0:2", "-o", out, "--no-video")
    assert code == 0, err
    ch = exr_channels(out / "frame_0001.exr")
    assert {"R", "G", "B", "A", "dd.y.T", "nn.X"} <= set(ch), set(ch)
    assert ch["A"][8, 8] == pytest.approx(1.0) and ch["A"][0, 0] == pytest.approx(0.0)
    import imageio.v3 as iio
    assert iio.imread(out / "frame_0001.png").shape == (16, 16, 3)
    stats = json.loads((out / "stats.json").read_text())
    assert "A" in stats["frames"][0]["channels"]
