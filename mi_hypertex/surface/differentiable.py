"""Shape derivatives of the extracted W = 0 surface (implicit-function theorem).

A vertex v on W(v; θ) = 0 moves with θ as dv/dθ = −(∂W/∂θ) ∇W / |∇W|² (the normal
velocity of the level set; its tangential part is arbitrary and taken as zero).  We build

    v = v0 − (W_θ(v0) − detach(W_θ(v0))) · g / |g|²,     g = ∇W(v0) (detached)

whose value is exactly v0 while its AD graph reaches every θ with gradients enabled, so
forward and reverse mode both give the implicit derivative.
"""

from __future__ import annotations

from contextlib import contextmanager

import drjit as dr
import mitsuba as mi
import numpy as np


def _param_dicts(field):
    """The dicts holding the field's continuous parameters: the field's own (alpha,
    smoothing) and, for our ``noise`` texture, its noise parameters."""
    dicts = [field.params]
    pert = getattr(field.perturbation, "__self__", None)      # SolidNoise.eval bound
    if pert is not None and isinstance(getattr(pert, "params", None), dict):
        dicts.append(pert.params)
    deformation = field.deformation                           # Ω⁻¹: 'time', 'stiffness', …
    if deformation is not None:
        dicts.append(deformation.params)
    for member in field.members or ():                        # a BlendField's objects
        dicts.extend(_param_dicts(member))
    return dicts


def primal_snapshot(field) -> tuple:
    """Hashable primal values of the parameters the surface depends on."""
    out = []
    for d in _param_dicts(field):
        for k in sorted(d):
            out.append((k, tuple(np.asarray(dr.detach(d[k]).numpy(), np.float64).ravel())))
    return tuple(out)


def has_grad(field) -> bool:
    return any(dr.grad_enabled(v) for d in _param_dicts(field) for v in d.values())


@contextmanager
def detached(field):
    """Evaluate the field with every parameter detached (no AD graph to θ, and no
    gradient leaking into θ from the spatial-gradient passes of the extraction)."""
    saved = [(d, dict(d)) for d in _param_dicts(field)]
    try:
        for d, values in saved:
            for k, v in values.items():
                dict.__setitem__(d, k, dr.detach(v))
        yield field
    finally:
        for d, values in saved:
            for k, v in values.items():
                dict.__setitem__(d, k, v)


def attach_derivative(field, v0: np.ndarray, min_grad: float = 1e-6) -> mi.Float:
    """Flat vertex positions (x0 y0 z0 x1 …) equal to ``v0`` in value and carrying
    dv/dθ = −(∂W/∂θ) ∇W/|∇W|² for every field parameter θ with gradients enabled.
    Where |∇W| < ``min_grad`` the derivative is zero."""
    v0 = np.asarray(v0, np.float32)
    p = mi.Point3f(v0[:, 0], v0[:, 1], v0[:, 2])
    if not has_grad(field):
        return mi.Float(v0.reshape(-1))
    with detached(field):
        _, g = field.grad(p)
    w = field.eval(p).w                              # AD graph to θ only (p detached)
    g2 = dr.squared_norm(g)
    scale = dr.select(g2 > min_grad * min_grad, -(w - dr.detach(w)) / g2, 0.0)
    v = p + scale * g
    return dr.ravel(v)                               # x0 y0 z0 x1 …, differentiable
