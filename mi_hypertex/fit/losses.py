"""Image losses of a fit, as a linear residual map followed by a penalty.

Every loss here is  L(img) = Σ_l w_l · mean(ρ(B_l (img − target))),  B_0 the identity and
B_{l+1} = D·B_l a 2×2 box average (blur and decimate: a blur pyramid), ρ = x² or |x|.
Writing it as a linear map R = [√(w_l/n_l)·B_l]_l followed by ρ gives, with the same code,

* the value and its image gradient dL/dimg = Rᵀ ρ'(R d) (reverse mode: Adam, BFGS);
* for ρ = x², the residual vector r = R d with L = Σ r², and the Jacobian columns
  R·(∂img/∂θ_j) from forward-mode image tangents (Levenberg–Marquardt, Gauss–Newton).

Images are small host arrays (H×W×3) by the time a loss sees them, so the pyramid is
NumPy reshapes; nothing loops over pixels in Python.  ``levels`` limits the pyramid, and
``coarsest_only`` / :meth:`Loss.stage` keep only the k coarsest levels, which is how the
fit's coarse-to-fine schedule blurs the loss first.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .params import FitError

__all__ = ["Loss", "l2", "l1", "multiscale", "make_loss", "LOSSES"]


@dataclass(frozen=True)
class Loss:
    """ρ ('l2' | 'l1') over the pyramid levels ``first .. levels-1`` (level 0: full
    resolution), each weighted equally."""

    penalty: str = "l2"        # 'l2' (squares: least-squares solvers work) or 'l1'
    levels: int = 1            # pyramid depth (1: the image alone)
    first: int = 0             # finest level used (coarse-to-fine stages raise it)

    @property
    def name(self) -> str:
        base = self.penalty if self.levels == 1 else f"multiscale-{self.penalty}"
        return base + (f"(levels {self.first}..{self.levels - 1})" if self.first else "")

    @property
    def least_squares(self) -> bool:
        return self.penalty == "l2"

    def stage(self, k: int, of: int) -> "Loss":
        """Stage k of ``of`` coarse-to-fine stages: the finest level used goes from the
        coarsest towards 0."""
        if self.levels == 1 or of <= 1:
            return self
        first = round((self.levels - 1) * (1.0 - k / (of - 1)))
        return replace(self, first=int(first))

    # -- the linear map R ------------------------------------------------------------
    def residual(self, diff: np.ndarray) -> np.ndarray:
        """R·diff for one image difference (H×W×C), or a stack (H×W×C×n) of tangents."""
        out, level = [], np.asarray(diff, np.float64)
        for l in range(self.levels):
            if l >= self.first:
                n = level.shape[0] * level.shape[1] * level.shape[2]
                out.append(level.reshape(n, -1) / np.sqrt(n * (self.levels - self.first)))
            if l + 1 < self.levels:
                level = _down(level)
        r = np.concatenate(out, axis=0)
        return r[:, 0] if np.ndim(diff) == 3 else r

    def adjoint(self, r: np.ndarray, shape) -> np.ndarray:
        """Rᵀ·r as an image of ``shape`` (H×W×C)."""
        shapes = [tuple(shape)]
        for _ in range(self.levels - 1):
            h, w, c = shapes[-1]
            shapes.append((h // 2, w // 2, c))
        used = shapes[self.first:]
        img, pos = None, len(r)
        for l in range(self.levels - 1, -1, -1):
            if img is not None:
                img = _up(img, shapes[l])
            if l >= self.first:
                s = shapes[l]
                n = s[0] * s[1] * s[2]
                pos -= n
                part = r[pos:pos + n].reshape(s) / np.sqrt(n * len(used))
                img = part if img is None else img + part
        return img

    # -- value and gradient ------------------------------------------------------------
    def value_and_grad(self, img: np.ndarray, target: np.ndarray):
        """(L, dL/dimg)."""
        r = self.residual(np.asarray(img, np.float64) - target)
        if self.penalty == "l2":
            return float(np.dot(r, r)), self.adjoint(2.0 * r, img.shape)
        return float(np.abs(r).sum()), self.adjoint(np.sign(r), img.shape)

    def value(self, img, target) -> float:
        r = self.residual(np.asarray(img, np.float64) - target)
        return float(np.dot(r, r)) if self.penalty == "l2" else float(np.abs(r).sum())


def _down(x: np.ndarray) -> np.ndarray:
    """2×2 box average (odd last row/column dropped); works on trailing stacks too."""
    h, w = (x.shape[0] // 2) * 2, (x.shape[1] // 2) * 2
    if h == 0 or w == 0:
        raise FitError("fit: the multiscale loss has more levels than the image allows")
    x = x[:h, :w]
    return 0.25 * (x[0::2, 0::2] + x[1::2, 0::2] + x[0::2, 1::2] + x[1::2, 1::2])


def _up(x: np.ndarray, shape) -> np.ndarray:
    """Adjoint of :func:`_down` into ``shape`` (zeros on a dropped row/column)."""
    out = np.zeros(shape, np.float64)
    q = 0.25 * x
    for dy in (0, 1):
        for dx in (0, 1):
            out[dy:2 * x.shape[0]:2, dx:2 * x.shape[1]:2] = q
    return out


def l2() -> Loss:
    """Mean squared error over pixels and channels."""
    return Loss("l2", 1)


def l1() -> Loss:
    """Mean absolute error (not a sum of squares: Adam or BFGS only)."""
    return Loss("l1", 1)


def multiscale(levels: int = 4, penalty: str = "l2") -> Loss:
    """Blur pyramid: the mean ρ of the difference at full, ½, ¼, … resolution, equally
    weighted (a smoother, wider-basined loss than L2 alone)."""
    if not (isinstance(levels, int) and levels >= 1):
        raise FitError(f"fit: multiscale 'levels' must be an integer >= 1, got {levels!r}")
    return Loss(penalty, levels)


LOSSES = {"l2": l2, "l1": l1, "multiscale": multiscale}


def make_loss(loss) -> Loss:
    """A :class:`Loss` from a Loss or a name ('l2', 'l1', 'multiscale')."""
    if isinstance(loss, Loss):
        return loss
    if isinstance(loss, str) and loss.lower() in LOSSES:
        return LOSSES[loss.lower()]()
    raise FitError(f"fit: unknown loss {loss!r}; use one of {', '.join(LOSSES)} or a "
                   "mi_hypertex.fit.losses.Loss")
