"""Preview frames of the particle motion (paper Fig. 9): the particles coloured by
stiffness and the deformed mesh Ω(H), drawn with matplotlib (imported here only)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def draw_frames(folder, model, times, positions, width: int = 640) -> list[str]:
    """One PNG per frame in ``folder``; returns their paths.  Axes are fixed over the
    whole sequence (the rest box grown by the largest displacement), the view follows
    Mitsuba's y-up convention."""
    from ..extras import require
    matplotlib = require("matplotlib", "preview", "mi-hypertex preview")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colors
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    k = model.stiffness_array()
    positive = k[k > 0]
    if len(positive) and positive.max() > 20 * positive.min():
        norm = colors.LogNorm(positive.min(), positive.max())
    else:
        norm = colors.Normalize(k.min(), max(k.max(), k.min() + 1e-12))
    lo = np.minimum(positions.min(axis=(0, 1)), model.rest.min(0))
    hi = np.maximum(positions.max(axis=(0, 1)), model.rest.max(0))
    centre, half = 0.5 * (lo + hi), 0.5 * float((hi - lo).max()) * 1.05
    mesh = model.faces is not None
    panels = 2 if mesh else 1
    dpi = 100
    size = (width / dpi, width / dpi / panels * 1.05)
    from ..atomic import atomic_output
    paths = []
    fig = plt.figure(figsize=size, dpi=dpi)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.94, wspace=0)
    for f, (t, x) in enumerate(zip(times, positions)):
        fig.clf()
        ax = fig.add_subplot(1, panels, 1, projection="3d")
        # matplotlib's z is up: show Mitsuba's (x, y, z) as (x, z, y)
        sc = ax.scatter(x[:, 0], x[:, 2], x[:, 1], c=k, cmap="viridis", norm=norm, s=2,
                        depthshade=False)
        _frame(ax, centre, half, f"particles, t = {t:.2f} s")
        fig.colorbar(sc, ax=ax, shrink=0.5, pad=0.0, label="stiffness")
        if mesh:
            ax = fig.add_subplot(1, panels, 2, projection="3d")
            tri = x[model.faces][:, :, [0, 2, 1]]
            ax.add_collection3d(Poly3DCollection(tri, facecolor=(0.8, 0.7, 0.5),
                                                 edgecolor=(0.3, 0.25, 0.2), linewidth=0.1))
            _frame(ax, centre, half, "deformed mesh Ω(H)")
        path = folder / f"frame_{f:04d}.png"
        with atomic_output(path) as tmp:
            fig.savefig(tmp, dpi=dpi)
        paths.append(str(path))
    plt.close(fig)
    return paths


def _frame(ax, centre, half, title):
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[2] - half, centre[2] + half)
    ax.set_zlim(centre[1] - half, centre[1] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=12, azim=-80)
    ax.set_title(title, fontsize=8)
    ax.set_axis_off()
