"""The declared field interface (mi_hypertex.field.base.FieldBase): every field the media
build is one, its optional parts are None where absent (a moved field forwards its inner
field's), w/grad agree with eval, and field.build assembles Field, Ω⁻¹ and the motion."""

import mitsuba as mi
import numpy as np

from helpers import blend, fur_ball, points
from mi_hypertex.anim.keys import transform_matrix
from mi_hypertex.field import build
from mi_hypertex.field.base import FieldBase
from mi_hypertex.field.blend import BlendField
from mi_hypertex.field.pseudo_implicit import Field
from mi_hypertex.field.transform import TransformedField

MOVE = mi.ScalarTransform4f(transform_matrix({"scale": 0.8, "rotate": [0, 1, 0, 30],
                                              "translate": [0.2, 0, 0]}).tolist())
SPRING = {"type": "particle_deformation", "stiffness": 10.0, "spacing": 0.25,
          "cutoff": 0.8, "time": 0.2}


def test_every_field_is_a_field_base_with_its_optional_parts():
    plain = mi.load_dict(fur_ball()).field
    assert isinstance(plain, Field) and isinstance(plain, FieldBase)
    assert plain.deformation is None and plain.skin is None and plain.members is None
    assert plain.to_local is None
    mixed = mi.load_dict(blend()).field
    assert isinstance(mixed, BlendField) and len(mixed.members) == 2
    assert mixed.deformation is None and mixed.to_local is None
    moved = mi.load_dict({**fur_ball(), "to_world": MOVE, "deformation": SPRING}).field
    assert isinstance(moved, TransformedField) and moved.to_local is not None
    assert moved.deformation is moved.inner.deformation is not None   # forwarded
    assert moved.members is None and moved.skin is None


def test_w_and_grad_follow_from_eval():
    p = points(np.random.default_rng(3).uniform(-1.2, 1.2, (64, 3)))
    for d in (fur_ball(), blend(), {**fur_ball(), "to_world": MOVE}):
        field = mi.load_dict(d).field
        w, g = field.grad(p)
        # separate kernels: float32 contraction may differ in the last digits
        np.testing.assert_allclose(np.array(field.w(p)), np.array(field.eval(p).w), atol=1e-5)
        np.testing.assert_allclose(np.array(w), np.array(field.w(p)), atol=1e-5)
        assert np.all(np.isfinite(np.array(g)))


def test_build_assembles_what_the_medium_builds():
    medium = mi.load_dict({**fur_ball(), "to_world": MOVE})
    inner = medium.field.inner
    attached = []
    field = build(inner.boundary, inner.skeleton, perturbation=inner.perturbation,
                  alpha=float(inner.params["alpha"][0]), phi_at=inner.phi_at,
                  attach=attached.append, to_world=np.array(MOVE.matrix))
    assert isinstance(field, TransformedField) and attached == [field.inner]
    p = points(np.random.default_rng(4).uniform(-1.2, 1.2, (256, 3)))
    np.testing.assert_allclose(np.array(field.w(p)), np.array(medium.field.w(p)), atol=1e-5)
    bare = build(inner.boundary, inner.skeleton)
    assert type(bare) is Field and bare.perturbation is None
