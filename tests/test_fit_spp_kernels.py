"""A fit's renders at a new spp reuse the kernels of the spp before (issue 12: the fit's
spp schedule and ``jacobian_spp`` render at 4, 16, 64, … spp).

Mitsuba's ``RBIntegrator.sample_rays`` divides by an opaque spp, but anything in the
traced IR that depends on the wavefront size (film pixels × spp) as a literal gives every
spp its own kernels: ``dr.mean`` over a spectrum's channels (Dr.Jit 1.5 scales by the
array's size over its width, both literals) in ``tracking.real_probability`` cost ~6 CPU s
of compiles per new spp on the fuzzy ball's 4-column Jacobian.  Here the residual and
the replayed Jacobian columns of ``hypertexture_volpath`` at 4 spp are rendered twice (the
first call may build caches), then at 8 and 16 spp: every JIT kernel those launch must be
found in Dr.Jit's in-memory cache (``dr.kernel_history()``'s ``cache_hit``; a kernel read
from the disk cache is a miss there, so the check does not depend on the disk cache)."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from helpers import ortho_scene, sphere_medium
from mi_hypertex.fit import Objective, l2, resolve

RES = 8


def _objective():
    medium = sphere_medium(profile="linear", density=4.0, albedo=0.7, alpha=0.6,
                           perturbation={"type": "noise", "frequency": 1.5,
                                         "fractal": "fbm", "octaves": 2, "seed": 5})
    scene = ortho_scene(medium, res=RES, spp=4, integrator="hypertexture_volpath",
                        max_depth=4)
    integrator = scene.integrator()
    integrator.null_margin = 0.2                 # as a fit renders
    target = np.zeros((RES, RES, 3))
    return Objective(scene, resolve(mi.traverse(scene), "alpha,density"),
                     [(scene.sensors()[0], target)], integrator, 4, l2())


def _missed(fn):
    """The JIT kernels ``fn()`` launched that were not in the in-memory kernel cache."""
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        fn()
        dr.sync_thread()
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    jit = [k for k in history if k["type"] == dr.KernelType.JIT]
    assert jit, "no kernel launched: the check would be empty"
    return [k["hash"] for k in jit if not k["cache_hit"]]


def test_a_new_spp_compiles_no_kernel():
    obj = _objective()
    theta = obj.start
    for seed in (1, 2):                          # the first call builds the caches
        obj.residual_jacobian(theta, seed)
        obj.residual(theta, seed)
    for spp in (8, 16):
        obj.spp = spp
        assert _missed(lambda: obj.residual_jacobian(theta, 3)) == [], \
            f"the Jacobian at {spp} spp compiled new kernels"
        assert _missed(lambda: obj.residual(theta, 4)) == [], \
            f"the residual at {spp} spp compiled new kernels"


def test_sample_groups_compile_no_kernel():
    """One wavefront developed as several sample groups (the Gauss–Newton sides'
    sub-pairs, Objective.residual_jacobian_groups) launches the kernels of one image."""
    obj = _objective()
    theta = obj.start
    for seed in (1, 2):
        obj.residual_jacobian(theta, seed)
        obj.residual(theta, seed)
    obj.spp = 16
    assert _missed(lambda: obj.residual_jacobian_groups(theta, 3, 4)) == [], \
        "the Jacobian's sample groups compiled new kernels"
    assert _missed(lambda: obj.residual_groups(theta, 4, 4)) == [], \
        "the residual's sample groups compiled new kernels"
