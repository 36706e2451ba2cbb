"""``--starts K --ray``: the starts of a fit run as Ray tasks (each worker reloads the
scene), the best is kept and every start is reported, as without Ray.  Skipped where Ray
is not installed (the ``anim`` extra)."""

from __future__ import annotations

import functools
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

import mi_hypertex  # noqa: E402
from mi_hypertex.fit import render_reference  # noqa: E402
from mi_hypertex.fit.strategies import fit_strategies  # noqa: E402

FUZZY = str(Path(__file__).resolve().parents[1] / "scenes" / "fuzzy_ball.xml")
SMALL = {"resx": "8", "resy": "8", "max_depth": "2"}


def test_starts_on_ray_report_every_start_and_keep_the_best():
    truth = mi_hypertex.load_file(FUZZY, SMALL)
    target = render_reference(truth, 64, seed=7, sensor=0)[..., :3]
    reload = functools.partial(mi_hypertex.load_file, FUZZY, dict(SMALL, alpha="0.5"))
    try:
        r = fit_strategies(reload(), target, "alpha", starts=2, ray=True, reload=reload,
                           spp=2, max_spp=4, iterations=1, error_bars=False)
    finally:
        ray.shutdown()
    assert len(r.starts) == 2 and sum(s["kept"] for s in r.starts) == 1
    kept = [s for s in r.starts if s["kept"]][0]
    assert kept["loss"] == min(s["loss"] for s in r.starts)
    assert all(0.0 < list(s["values"].values())[0] < 1.0 for s in r.starts), r.starts
    # the starts differ (the second is spread about the first) and so do their fits
    assert list(r.starts[0]["start"].values()) != list(r.starts[1]["start"].values())
