"""The record of a fit: fitted values, loss, iterations, wall time and the curve."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = ["FitResult", "Recorder", "FitNote"]


class FitNote(UserWarning):
    """A finding of a running fit (e.g. unknowns the images determine only as a
    combination), issued when there is no progress bar to print it above."""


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
    #: standard error of each fitted value: LM/GN with their own sub-pairs, the
    #: covariance of the point returned (the last step's end, shrunk or damped as it
    #: was taken: gauss_newton.endpoint_covariance), else the sandwich of K pairs at the
    #: result; from the measured render and target noise (empty where not computed)
    errors: dict = field(default_factory=dict)
    covariance: list | None = None           # n×n, in θ, order of ``names``
    short_names: dict = field(default_factory=dict)   # key -> the shortest unique name
    starts: list[dict] = field(default_factory=list)  # --starts K: every start's outcome
    log: list[dict] = field(default_factory=list)     # per-iteration events (GN/LM)
    final_spp: int | None = None
    #: combinations of unknowns the images do not determine (``names``, ``weights``,
    #: ``eigenvalue``, ``se``, ``message``, where it was measured)
    identifiability: list[dict] = field(default_factory=list)
    #: what the error bars cost: pairs, spp, Jacobians, seconds, cpu_seconds, polished
    error_cost: dict = field(default_factory=dict)
    #: LM/GN: True when the fit stopped at its noise floor or by ``precision``, False
    #: when its time budget or iteration count stopped it (its standard errors then
    #: measure the last step's render noise, not the distance to the optimum); None for
    #: the other optimisers, which have no such test
    converged: bool | None = None
    #: LM/GN at the default max_spp / jacobian_spp: what one pair at the start measured
    #: and the plan chosen from it (:class:`mi_hypertex.fit.fit.SppPlan`: max_spp,
    #: jacobian_spp, R, predicted_se, …); None when both were given
    spp_plan: dict | None = None

    def table(self) -> list[str]:
        """One line per unknown: start -> fitted ± standard error."""
        out = []
        for n in self.names:
            se = self.errors.get(n)
            err = f" ± {se:.3g}" if se is not None and se == se else ""
            out.append(f"{self.short_names.get(n, n)}: {self.start[n]:.6g} -> "
                       f"{self.values[n]:.6g}{err}")
        if self.converged is False and self.errors:
            out.append("not converged (see the message): the ± are the last step's "
                       "render noise, not its distance to the optimum")
        return out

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
                 callback=None, short: dict | None = None, clock: str = "wall"):
        self.names = names
        self.short = dict(short or {})          # label -> the name shown on the bar
        self.curve: list[dict] = []
        self.iteration = 0
        self.t0 = time.perf_counter()
        self.c0 = time.process_time()
        self.callback = callback
        self.clock = clock
        self.notes: list[str] = []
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

    def record(self, loss: float, theta, spp: int | None = None,
               kind: str = "iterate") -> None:
        """One curve entry; ``kind``: 'iterate' (a point the optimiser stands on),
        'accepted' (a tested step it took: it stands there from then on), 'trial' (a
        tested step it rejected) or 'final'."""
        entry = {"iteration": self.iteration,
                 "seconds": time.perf_counter() - self.t0,
                 "cpu_seconds": time.process_time() - self.c0, "loss": float(loss),
                 "params": {n: float(t) for n, t in zip(self.names, theta)},
                 "kind": kind}
        if spp is not None:
            entry["spp"] = int(spp)
        self.curve.append(entry)
        if self.bar is not None:
            shown = {self.short.get(n, n): f"{float(t):.4g}"
                     for n, t in zip(self.names, theta)}
            if spp is not None:
                shown["spp"] = int(spp)
            self.bar.set_postfix(loss=f"{loss:.3g}", **shown)
        if self.callback is not None:
            self.callback(entry)

    def note(self, message: str) -> None:
        """A finding to tell the user now (printed above the progress bar, or on stderr
        when there is no bar) and keep."""
        import sys
        import warnings
        self.notes.append(message)
        if self.bar is not None:
            self.bar.write(f"note: {message}", file=sys.stderr)
        else:
            warnings.warn(message, FitNote, stacklevel=3)

    @property
    def seconds(self) -> float:
        return time.perf_counter() - self.t0

    @property
    def elapsed(self) -> float:
        """Seconds on the budget's clock: wall, or this process's CPU time."""
        return self.seconds if self.clock == "wall" else time.process_time() - self.c0

    def close(self):
        if self.bar is not None:
            self.bar.close()
