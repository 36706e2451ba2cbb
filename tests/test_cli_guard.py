"""Issue 15 through the command line: the final-pixel guard, atomic outputs, output paths
checked first, one-line argument errors, honest resume, Ctrl-C between passes.

Tiny scenes (16×16, a few spp) so each test takes a second or two."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from helpers import CLI_SCENE as TINY

import mi_hypertex  # noqa: F401
from mi_hypertex.cli import main
from mi_hypertex.guard import NonFinitePixelsError, check_pixels, pass_counts

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

POWER = """\
<scene version="3.0.0">
  <default name="spp" value="2"/>
  <default name="resx" value="12"/>
  <default name="resy" value="12"/>
  <integrator type="hypertexture_volpath"><integer name="max_depth" value="4"/></integrator>
  <sensor type="perspective">
    <float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm">
      <integer name="width" value="$resx"/>
      <integer name="height" value="$resy"/>
    </film>
    <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
  </sensor>
  <emitter type="constant"><rgb name="radiance" value="1"/></emitter>
  <shape type="sphere">
    <float name="radius" value="1.6"/>
    <bsdf type="null"/>
    <medium type="hypertexture" name="interior">
      <shape type="sphere" name="boundary"/>
      <string name="skeleton" value="point 0 0 0"/>
      <string name="profile" value="power"/>
      <float name="exponent" value="2"/>
      <float name="density" value="5"/>
    </medium>
  </shape>
</scene>
"""


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.xml"
    path.write_text(TINY)
    return path


@pytest.fixture
def power(tmp_path):
    path = tmp_path / "power.xml"
    path.write_text(POWER)
    return path


def _pair(tmp_path, capsys, tiny, name="out"):
    exr = tmp_path / f"{name}.exr"
    assert run_cli(capsys, "render", tiny, "-o", exr, "-q")[0] == 0
    return exr, exr.with_suffix(".png"), exr.read_bytes(), exr.with_suffix(".png").read_bytes()


# ----------------------------------------------------------------- final-pixel guard
def test_check_pixels_reports_count_and_place():
    img = np.ones((4, 5, 3), np.float32)
    check_pixels(img)
    img[1, 3, 0] = np.nan
    img[2, 0, :] = np.inf
    with pytest.raises(NonFinitePixelsError) as info:
        check_pixels(img, "of frame 7 (alpha = 0.5)")
    e = info.value
    assert e.count == 4 and e.where == [(3, 1), (0, 2)]
    assert "1 NaN, 3 Inf" in str(e) and "2 of 20 pixels" in str(e) and "frame 7" in str(e)


def test_render_with_nan_pixels_exits_2_and_keeps_the_old_pair(tmp_path, capsys, tiny):
    exr, png, old_exr, old_png = _pair(tmp_path, capsys, tiny)
    code, _, err = run_cli(capsys, "render", tiny, "-o", exr, "-q", "-D", "radiance=nan")
    assert code == 2 and "Traceback" not in err
    assert "non-finite" in err and "768 NaN" in err and "radiance=nan" in err
    assert exr.read_bytes() == old_exr and png.read_bytes() == old_png
    assert sorted(os.listdir(tmp_path)) == ["out.exr", "out.png", "tiny.xml"]


def test_animate_bad_timeline_value_is_refused_before_frame_1(tmp_path, capsys, power):
    """`animate power.xml --timeline exp_neg.json` ended in a FloatingPointError traceback."""
    timeline = tmp_path / "exp_neg.json"
    timeline.write_text(json.dumps({"tracks": {"exponent": [[0, 2.0], [2, -1.0]]}}))
    out = tmp_path / "anim"
    code, _, err = run_cli(capsys, "animate", power, "--timeline", timeline, "--frames",
                           "0:3", "-o", out, "-q", "--no-video")
    assert code == 2 and "Traceback" not in err
    assert "'exponent' must be a positive" in err and "track 'exponent', frame 2" in err
    assert not list(out.glob("frame_*"))                   # nothing rendered at all


# ----------------------------------------------------------------- atomic outputs
def test_png_directory_in_the_way_fails_before_rendering(tmp_path, capsys, tiny):
    exr, png, old_exr, _ = _pair(tmp_path, capsys, tiny)
    png.unlink()
    png.mkdir()
    code, _, err = run_cli(capsys, "render", tiny, "-o", exr, "-q")
    assert code == 2 and "directory" in err and "Traceback" not in err
    assert exr.read_bytes() == old_exr                     # the EXR was not overwritten


def test_failed_write_keeps_the_old_pair(tmp_path, capsys, tiny, monkeypatch):
    """A full disk while writing the PNG: the good EXR and PNG stay as they were."""
    exr, png, old_exr, old_png = _pair(tmp_path, capsys, tiny)
    import mi_hypertex.images as images
    write = images._write

    def full(path, image):
        if str(path).endswith(".png"):
            with open(path, "wb") as f:
                f.write(b"\x89PNG half")
            raise OSError(28, "No space left on device")
        write(path, image)
    monkeypatch.setattr(images, "_write", full)
    code, _, err = run_cli(capsys, "render", tiny, "-o", exr, "-q", "-D", "radiance=2")
    assert code == 2 and "No space left" in err
    assert exr.read_bytes() == old_exr and png.read_bytes() == old_png
    assert sorted(os.listdir(tmp_path)) == ["out.exr", "out.png", "tiny.xml"]


def test_fit_checks_its_output_paths_before_fitting(tmp_path, capsys, tiny):
    report_dir = tmp_path / "report.json"
    report_dir.mkdir()
    code, _, err = run_cli(capsys, "fit", tiny, "--target", tmp_path / "missing.exr",
                           "--params", "radiance", "--report", report_dir, "-q")
    assert code == 2 and "directory" in err and "missing.exr" not in err


# ----------------------------------------------------------------- argument errors
def test_argument_errors_are_one_line(capsys):
    code, _, err = run_cli(capsys, "render")
    assert code == 2 and "usage:" not in err
    assert len(err.strip().splitlines()) == 1 and "error:" in err


def test_huge_spp_is_a_clear_error(tmp_path, capsys, tiny):
    code, _, err = run_cli(capsys, "render", tiny, "-o", tmp_path / "x.exr", "--spp",
                           "4294967297")
    assert code == 2 and "positive integer <= 2147483647" in err and "drjit" not in err


# ----------------------------------------------------------------- honest resume
def _animate(capsys, scene, out, *extra):
    return run_cli(capsys, "animate", scene, "--frames", "0:2", "-o", out, "-q",
                   "--no-video", *extra)


def _mtimes(out):
    return {p.name: p.stat().st_mtime_ns for p in out.glob("frame_*")}


def test_resume_rerenders_frames_with_other_settings(tmp_path, capsys, power):
    out = tmp_path / "anim"
    assert _animate(capsys, power, out, "--spp", "2", "--res", "12x12")[0] == 0
    code, stdout, err = _animate(capsys, power, out, "--spp", "3", "--res", "8x8")
    assert code == 0, err
    assert "other settings" in err and "2 frame(s) rendered" in stdout
    stats = json.loads((out / "stats.json").read_text())
    assert [e["size"] for e in stats["frames"]] == [[8, 8], [8, 8]]
    for f in (0, 1):
        record = json.loads((out / f"frame_{f:04d}.json").read_text())
        assert record["settings"]["spp"] == 3 and record["settings"]["res"] == [8, 8]
    # same settings again: everything trusted, nothing rendered
    before = _mtimes(out)
    code, stdout, err = _animate(capsys, power, out, "--spp", "3", "--res", "8x8")
    assert code == 0 and "0 frame(s) rendered, 2 skipped" in stdout and _mtimes(out) == before


def test_resume_rerenders_empty_or_unreadable_frames(tmp_path, capsys, power):
    out = tmp_path / "anim"
    assert _animate(capsys, power, out)[0] == 0
    (out / "frame_0001.exr").write_bytes(b"")               # zero-byte frame
    (out / "frame_0000.png").write_bytes(b"\x89PNG truncated")
    code, stdout, err = _animate(capsys, power, out)
    assert code == 0, err
    assert "2 frame(s) rendered" in stdout and "unreadable" in err
    assert (out / "frame_0001.exr").stat().st_size > 0


def test_stats_are_rebuilt_from_the_frames_on_disk(tmp_path, capsys, power):
    out = tmp_path / "anim"
    assert _animate(capsys, power, out)[0] == 0
    first = json.loads((out / "stats.json").read_text())["frames"]
    stats = json.loads((out / "stats.json").read_text())
    stats["frames"] = stats["frames"][:1]                  # an entry lost in a crash
    (out / "stats.json").write_text(json.dumps(stats))
    code, stdout, _ = _animate(capsys, power, out)
    assert code == 0 and "0 frame(s) rendered, 2 skipped" in stdout
    assert json.loads((out / "stats.json").read_text())["frames"] == first
    (out / "stats.json").unlink()
    assert _animate(capsys, power, out)[0] == 0
    assert json.loads((out / "stats.json").read_text())["frames"] == first


# ----------------------------------------------------------------- Ctrl-C
def test_pass_counts_keep_each_pass_small():
    assert pass_counts(16, 256 * 256) == [16]                  # 1M samples: one pass
    assert pass_counts(64, 512 * 512) == [4] * 16              # at most 2^20 per pass
    assert pass_counts(5, 4096 * 4096) == [1] * 5
    assert pass_counts(10, 64, passes=3) == [4, 3, 3]
    assert sum(pass_counts(1000, 1 << 20)) == 1000


def test_ctrl_c_stops_a_render_between_passes(tmp_path, tiny):
    """A render of 64×64 × 65536 spp (256 passes: many minutes here) stops at SIGINT."""
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "mi_hypertex.cli", "render", str(tiny),
                             "-o", str(tmp_path / "x.exr"), "--res", "64x64", "--spp",
                             "65536"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=env)
    try:
        seen = b""
        while b"spp" not in seen and proc.poll() is None:    # the progress bar: passes run
            seen += proc.stderr.read(1)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 2 and b"interrupted" in err, (seen + err)[-2000:]
    assert not (tmp_path / "x.exr").exists()
