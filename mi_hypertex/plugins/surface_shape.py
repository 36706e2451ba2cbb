"""The ``hypertexture_surface`` shape: the W = 0 surface of a ``hypertexture`` field as a
Mitsuba triangle mesh, usable with any BSDF and any integrator."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..surface.extract import extract_surface

NAME = "hypertexture_surface"


class HypertextureSurface(mi.Mesh):
    r"""
    Hypertexture surface (:monosp:`hypertexture_surface`)
    ------------------------------------------------------

    The hard hypertexture of Dischler's paper (§2.1, Fig. 1 right, Fig. 10 bottom): the
    isosurface W = 0 of the field of a ``hypertexture`` medium (W > 0 inside), extracted
    once when the scene loads as a triangle mesh with the nested BSDF.  One field
    description, two consumers: the same medium can also be rendered as a volume.

    .. list-table::
       :header-rows: 1

     * - Parameter
       - Type
       - Default
       - Meaning
     * - field
       - nested or referenced medium
       - (required)
       - A ``hypertexture`` medium; only its field (boundary, skeleton, projection,
         perturbation, alpha, phi_at) is used, its density/albedo/phase are ignored.
     * - resolution
       - integer
       - 128
       - Fine cells along the longest axis of the field's bounds, in [8, 1024].  Only a
         narrow band of 8³-cell blocks around W = 0 is evaluated (coarse-to-fine, see
         :mod:`mi_hypertex.surface.extract`).
     * - refine_steps
       - integer
       - 4
       - Newton steps moving every vertex onto W = 0 along the exact ∇W (AD), in [0, 32].
     * - (nested bsdf)
       - bsdf
       - diffuse
       - Any Mitsuba BSDF (``conductor`` for the metallic teapot, ``principled``, …).

    Vertex normals are −∇W/|∇W| at the refined vertices (the marching-cubes normal where
    ∇W vanishes).  The field is in world space: ``to_world`` is not supported.
    Features thinner than about two cells may be lost; raise ``resolution``.

    .. code-block:: xml

        <shape type="hypertexture_surface">
            <integer name="resolution" value="192"/>
            <medium type="hypertexture" name="field">
                <shape type="sphere" name="boundary"/>
                <string name="skeleton" value="point 0 0 0"/>
                <texture type="noise" name="perturbation"/>
                <float name="alpha" value="0.4"/>
            </medium>
            <bsdf type="conductor">
                <string name="material" value="Au"/>
            </bsdf>
        </shape>
    """

    def __init__(self, props: mi.Properties):
        if "to_world" in props:
            raise ValueError(f"{NAME}: 'to_world' is not supported: the field of 'field' "
                             "is in world space (transform its boundary and skeleton)")
        medium = props.get("field", None) if "field" in props else None
        if medium is None or not hasattr(medium, "field"):
            got = "nothing" if medium is None else type(medium).__name__
            raise ValueError(f"{NAME}: 'field' must be a nested or referenced "
                             f"'hypertexture' medium, got {got}")
        resolution = _int(props, "resolution", 128, 8, 1024)
        refine_steps = _int(props, "refine_steps", 4, 0, 32)
        info: dict = {}
        v, f, n = extract_surface(medium.field, resolution, refine_steps, info=info)
        self.extraction = info          # statistics (blocks, evaluations, watertight, …)
        self.field_medium = medium
        super().__init__(props.id() or NAME, len(v), len(f), props,
                         has_vertex_normals=True)
        params = mi.traverse(self)
        params["vertex_positions"] = mi.Float(v.reshape(-1))
        params["faces"] = mi.UInt32(f.reshape(-1).astype(np.uint32))
        params["vertex_normals"] = mi.Float(n.reshape(-1))
        params.update()

    def to_string(self):
        return (f"HypertextureSurface[vertices={self.vertex_count()}, "
                f"faces={self.face_count()}, watertight={self.extraction.get('watertight')}]")


def _int(props, key, default, lo, hi):
    value = props.get(key, default) if key in props else default
    if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value \
            or not lo <= value <= hi:
        raise ValueError(f"{NAME}: '{key}' must be an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


def register():
    mi.register_shape(NAME, lambda props: HypertextureSurface(props))
