"""Inverse tuning: fit α and the noise parameters (any continuous ``mi.traverse`` key) to
target images, with standard errors: Levenberg–Marquardt / Gauss–Newton on unbiased
normal equations from independent renders (:mod:`.gauss_newton`, the default), Dr.Jit's
Adam, or optimistix (BFGS, fixed-seed LM / Gauss–Newton) through a JAX bridge whose
derivatives come from Dr.Jit.

    from mi_hypertex.fit import fit
    result = fit(scene, "target.exr", "alpha,perturbation.frequency", optimizer="lm")

JAX and optimistix load only when an optimistix optimiser is chosen (``pip install
'mi-hypertex[fit]'``).  Modules: :mod:`.params` (names, bounds, targets), :mod:`.losses`,
:mod:`.objective` (renders and derivatives; ``render_reference``, reproducible target
images), :mod:`.gauss_newton` (LM / GN, the end polish, the error bars), :mod:`.fit` (the
entry point, the spp plan), :mod:`.split_spp`, :mod:`.strategies` (several starts, film
levels), :mod:`.adam`, :mod:`.bridge`, :mod:`.result`, :mod:`.xml` (writing fitted values
into a scene file).
"""

from .fit import OPTIMIZERS, fit
from .losses import Loss, l1, l2, multiscale
from .objective import (ForwardModeError, Objective, choose_integrator, render_reference,
                        supports_forward)
from .params import FitError, read_target, resolve
from .result import FitResult

__all__ = ["fit", "OPTIMIZERS", "Loss", "l1", "l2", "multiscale", "ForwardModeError",
           "Objective", "choose_integrator", "supports_forward", "render_reference",
           "FitError", "read_target", "resolve", "FitResult"]
