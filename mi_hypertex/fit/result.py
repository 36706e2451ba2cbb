"""The record of a fit: fitted values, loss, iterations, wall time and the curve."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = ["FitResult", "Recorder"]


@dataclass
class FitResult:
    """What :func:`mi_hypertex.fit.fit` returns (and ``mi-hypertex fit --report`` writes).

    ``curve`` holds one entry per loss evaluation: ``iteration`` (derivative evaluations
    so far: Adam steps, LM/GN Jacobians, BFGS gradients), ``seconds`` since the start,
    ``loss`` (for Adam the stochastic loss of that step's seed) and ``params`` (θ)."""

    optimizer: str
    integrator: str
    loss_name: str
    spp: int
    names: list[str]                 # the unknowns, as traverse keys (``key[i]``)
    start: dict[str, float]
    values: dict[str, float]         # fitted θ
    loss: float                      # loss at the fitted values (the final evaluation)
    iterations: int
    evaluations: int                 # primal renders of the target set
    seconds: float
    message: str = ""
    curve: list[dict] = field(default_factory=list)
    stages: list[dict] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)

    def to_json(self, path=None, indent: int = 1) -> str:
        text = json.dumps(self.to_dict(), indent=indent, default=float)
        if path is not None:
            from ..atomic import write_text
            write_text(path, text + "\n")
        return text

    def plot(self, path, truth: dict | None = None) -> None:
        """Loss and parameters against iteration and seconds (matplotlib, lazily)."""
        from ..extras import require
        matplotlib = require("matplotlib", "fit", "the fit's plot")
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        it = np.array([c["iteration"] for c in self.curve])
        sec = np.array([c["seconds"] for c in self.curve])
        loss = np.array([c["loss"] for c in self.curve])
        fig, ax = plt.subplots(2, 2, figsize=(10, 6.5))
        for col, (x, label) in enumerate(((it, "iteration"), (sec, "seconds"))):
            ax[0, col].semilogy(x, np.maximum(loss, 1e-30), ".-")
            ax[0, col].set_xlabel(label)
            ax[0, col].set_ylabel(f"loss ({self.loss_name})")
            for name in self.names:
                v = np.array([c["params"][name] for c in self.curve])
                line, = ax[1, col].plot(x, v, ".-", label=name.split(".")[-1]
                                        if len(name) > 24 else name)
                if truth and name in truth:
                    ax[1, col].axhline(truth[name], color=line.get_color(), ls=":")
            ax[1, col].set_xlabel(label)
            ax[1, col].set_ylabel("θ")
        ax[1, 0].legend(fontsize=8)
        fig.suptitle(f"{self.optimizer} · {self.integrator} · {self.spp} spp")
        fig.tight_layout()
        from ..atomic import atomic_output
        try:
            with atomic_output(path) as tmp:
                fig.savefig(tmp, dpi=110)
        finally:
            plt.close(fig)


class Recorder:
    """Collects the curve while an optimiser runs, and updates a tqdm bar."""

    def __init__(self, names, total: int, progress: bool = False, desc: str = "fit",
                 callback=None):
        self.names = names
        self.curve: list[dict] = []
        self.iteration = 0
        self.t0 = time.perf_counter()
        self.callback = callback
        self.bar = None
        if progress:
            import sys

            from tqdm import tqdm
            self.bar = tqdm(total=total, desc=desc, unit="it", file=sys.stderr,
                            dynamic_ncols=True)

    def step(self, k: int = 1):
        self.iteration += k
        if self.bar is not None:
            self.bar.update(k)

    def record(self, loss: float, theta) -> None:
        entry = {"iteration": self.iteration,
                 "seconds": time.perf_counter() - self.t0, "loss": float(loss),
                 "params": {n: float(t) for n, t in zip(self.names, theta)}}
        self.curve.append(entry)
        if self.bar is not None:
            self.bar.set_postfix(loss=f"{loss:.4g}")
        if self.callback is not None:
            self.callback(entry)

    @property
    def seconds(self) -> float:
        return time.perf_counter() - self.t0

    def close(self):
        if self.bar is not None:
            self.bar.close()
