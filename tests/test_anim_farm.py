"""Frames as Ray tasks (mi_hypertex.anim.farm) on a local Ray instance with 2 CPUs:
the same frames as a local render, in order, and a failing frame retried and reported.
Skipped without Ray (the `anim` extra)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

ray = pytest.importorskip("ray")

import mitsuba as mi  # noqa: E402

import mi_hypertex  # noqa: E402,F401
from mi_hypertex.anim import FrameJob, FrameRenderer, Timeline, render_animation  # noqa: E402
from mi_hypertex.anim.farm import FarmError, ray_frames  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FUR = os.path.join(ROOT, "scenes", "fur_ball.xml")
TIMELINE = Timeline(interpolation="linear").add(
    "perturbation.offset", [(0, [0, 0, 0]), (3, [0.6, 0.3, 0])]).add("alpha",
                                                                     [(0, 0.6), (3, 0.9)])


@pytest.fixture(scope="module")
def local_ray():
    root = os.path.dirname(os.path.dirname(mi_hypertex.__file__))
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             configure_logging=False, runtime_env={"env_vars": {"PYTHONPATH": path}})
    yield
    ray.shutdown()


def job():
    return FrameJob(scene=FUR, timeline=TIMELINE, spp=2, res=(16, 16), seed=3,
                    variant=mi.variant())


def test_two_workers_give_the_local_frames_in_order(local_ray):
    messages = []
    got = list(ray_frames(job(), [0, 1, 2, 3], workers=2, log=messages.append))
    assert [f for f, _, _ in got] == [0, 1, 2, 3]
    assert len({e["worker"] for _, _, e in got}) == 2          # both workers rendered
    local = FrameRenderer(job())
    for frame, image, entry in got:
        ref, ref_entry = local.render(frame)
        assert entry["seed"] == ref_entry["seed"] and entry["attempts"] == 1
        # same seed and parameters: equal up to the order of the film's atomic adds
        np.testing.assert_allclose(image, ref, rtol=1e-4, atol=1e-5)
    # each worker compiles (or loads) its kernels once; its later frames compile none
    by_worker = {}
    for _, _, e in got:
        by_worker.setdefault(e["worker"], []).append(e["kernels_compiled"])
    assert all(sum(k[1:]) == 0 for k in by_worker.values()), by_worker


def failing_once(frames):
    """A Ray task body that fails the first attempt of ``frames``, else renders.  A
    closure, so that Ray's cloudpickle sends it by value (workers cannot import tests)."""
    from mi_hypertex.anim.farm import render_task

    def task(job, frame, attempt, cpus):
        if frame in frames and attempt == 0:
            raise RuntimeError(f"injected failure of frame {frame} (attempt {attempt + 1})")
        return render_task(job, frame, attempt, cpus)
    return task


def test_a_failing_frame_is_retried_and_reported(local_ray, tmp_path):
    messages = []
    got = list(ray_frames(job(), [0, 1, 2], workers=2, log=messages.append,
                          task=failing_once({1})))
    assert [f for f, _, _ in got] == [0, 1, 2]
    entry = got[1][2]
    assert entry["attempts"] == 2 and "injected failure of frame 1" in entry["errors"][0]
    assert any("frame 1 failed (attempt 1)" in m and "retrying" in m for m in messages)
    # no retries left: the frame is reported, the others still come back
    messages.clear()
    with pytest.raises(FarmError, match=r"frame\(s\) \[2\] failed after 1 attempts"):
        out = list(ray_frames(job(), [1, 2], workers=2, retries=0, log=messages.append,
                              task=failing_once({2})))
    # through render_animation: stats.json records the retry
    out = tmp_path / "out"
    render_animation(job(), out, (0, 2), ray="auto", progress=False, video=False,
                     log=messages.append)
    stats = json.loads((out / "stats.json").read_text())
    assert [e["frame"] for e in stats["frames"]] == [0, 1]
    assert all("worker" in e for e in stats["frames"])
