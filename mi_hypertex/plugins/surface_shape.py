"""The ``hypertexture_surface`` shape: the W = 0 surface of a ``hypertexture`` field as a
Mitsuba triangle mesh, usable with any BSDF and any integrator."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..surface.differentiable import attach_derivative, detached, has_grad, primal_snapshot
from ..surface.extract import extract_surface
from ..validation import read

NAME = "hypertexture_surface"


class HypertextureSurface(mi.Mesh):
    r"""
    Hypertexture surface (:monosp:`hypertexture_surface`)
    ------------------------------------------------------

    The hard hypertexture of Dischler's paper (§2.1, Fig. 1 right, Fig. 10 bottom): the
    isosurface W = 0 of the field of a ``hypertexture`` medium (W > 0 inside), extracted
    once when the scene loads as a triangle mesh with the nested BSDF.  One field
    description, two consumers: the same medium can also be rendered as a volume.

    .. pluginparameters::

     * - field
       - |medium|
       - A ``hypertexture`` (or ``hypertexture_blend``) medium; only its field (boundary, skeleton, projection,
         perturbation, alpha, phi_at) is used, its density/albedo/phase are ignored.
         (required)
     * - resolution
       - |int|
       - Fine cells along the longest axis of the field's bounds, in [8, 1024].  Only a
         narrow band of 8³-cell blocks around W = 0 is evaluated (coarse-to-fine, see
         :mod:`mi_hypertex.surface.extract`). (Default: 128)
     * - refine_steps
       - |int|
       - Newton steps moving every vertex onto W = 0 along the exact ∇W (AD), in [0, 32].
         (Default: 4)
     * - (nested bsdf)
       - |bsdf|
       - Any Mitsuba BSDF (``conductor`` for the metallic teapot, ``principled``, …).
         (Default: diffuse)

    Vertex normals are −∇W/|∇W| at the refined vertices (the marching-cubes normal where
    ∇W vanishes).  The field is in world space: ``to_world`` is not supported.

    **Differentiable parameters.**  The medium is traversed as the child ``field``, so
    ``mi.traverse`` lists ``<id>.field.alpha``, ``<id>.field.perturbation.offset``
    (``frequency``, ``amplitude``, ``lacunarity``, ``gain``) and ``<id>.field.smoothing``
    next to the mesh's own buffers.  After ``params.update()``:

    * a new *value* of a field parameter re-extracts the mesh (every parameter detached,
      so no AD graph is built; about 0.5 s at resolution 64): the surface follows exactly,
      topology included.  Re-extraction on every value change, because a first-order
      move of the old vertices would drift off W = 0 and could not change topology.
    * gradients switched on (same values) only relink the AD graph: the vertex positions
      become v = v0 − (W_θ(v0) − detach(W_θ(v0)))·∇W/|∇W|² (value v0, derivative the
      implicit-function dv/dθ = −(∂W/∂θ)·∇W/|∇W|², zero where |∇W| < 1e-6), so
      ``prb_projective`` / ``direct_projective`` give shape gradients, silhouettes
      included, in reverse and forward mode.

    Not supported: derivatives of the vertex normals (they stay the detached exact
    normals, so the interior shading term through the normal is missing; silhouette and
    position terms are there), derivatives through a perturbation texture other than our
    ``noise`` (its parameters are not detached during extraction either), and parameters
    whose change alters W discontinuously (``phi_at``, the projection, the skeleton).
    Change ``alpha`` etc. through the traversed keys: ``mi.traverse`` of the medium alone
    does not notify this shape.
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
                             f"'hypertexture' or 'hypertexture_blend' medium, got {got}")
        self.resolution = read(props, NAME, "resolution", 128)
        self.refine_steps = read(props, NAME, "refine_steps", 4)
        self.field_medium = medium
        self.field = medium.field       # W (Field), as the ray-marcher exposes it
        v, f, n = self._extract()
        super().__init__(props.id() or NAME, len(v), len(f), props,
                         has_vertex_normals=True)
        self._write(v, f)

    # -- extraction and derivatives ---------------------------------------------------
    def _extract(self):
        """Extract W = 0 with every field parameter detached: the only AD graphs built
        are Field.grad's spatial ones (one pass per launch, freed at once); nothing
        reaches θ.  (Not dr.suspend_grad: that would switch off those ∇W passes too.)"""
        field = self.field_medium.field
        info: dict = {}
        with detached(field):
            v, f, n = extract_surface(field, self.resolution, self.refine_steps, info=info)
        self.extraction = info          # statistics (blocks, evaluations, watertight, …)
        self._v0, self._n0 = v, n       # detached positions and exact normals (N, 3)
        self._primal = primal_snapshot(field)
        return v, f, n

    def _write(self, v, f=None):
        """Positions (flat mi.Float, maybe with an AD graph, or (N, 3) numpy), faces if
        new, and always the exact normals (naming them keeps the Mesh from recomputing
        area-weighted normals from the positions)."""
        params = mi.traverse(self)
        keys = ["vertex_positions", "vertex_normals"]
        params["vertex_positions"] = (v if isinstance(v, mi.Float)
                                      else mi.Float(np.asarray(v, np.float32).reshape(-1)))
        params["vertex_normals"] = mi.Float(np.asarray(self._n0, np.float32).reshape(-1))
        if f is not None:
            params["faces"] = mi.UInt32(np.asarray(f).reshape(-1).astype(np.uint32))
            keys.append("faces")
        mi.Mesh.parameters_changed(self, keys)

    # -- Mitsuba interface --------------------------------------------------------------
    def traverse(self, cb):
        mi.Mesh.traverse(self, cb)
        # the field as a child: 'field.alpha', 'field.perturbation.offset', … reach
        # parameters_changed below after an update of the medium's parameters
        cb.put("field", self.field_medium, mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys=[]):
        mesh_keys = [k for k in keys if not k.startswith("field")]
        if keys and len(mesh_keys) == len(keys):      # only our own buffers changed
            mi.Mesh.parameters_changed(self, keys)
            return
        field = self.field_medium.field
        if primal_snapshot(field) != self._primal:     # a new value: positions follow
            v, f, n = self._extract()
            self._write(attach_derivative(field, v), f)
        elif has_grad(field) or dr.grad_enabled(mi.traverse(self)["vertex_positions"]):
            # same values, gradients switched on (or off): relink the AD graph only
            self._write(attach_derivative(field, self._v0))

    def to_string(self):
        return (f"HypertextureSurface[vertices={self.vertex_count()}, "
                f"faces={self.face_count()}, watertight={self.extraction.get('watertight')}]")


def register():
    mi.register_shape(NAME, lambda props: HypertextureSurface(props))
