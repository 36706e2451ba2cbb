"""The boundary H (paper §2.1) and the ray queries the projections need.

R, the point where the line from G through P leaves H, is the first hit of a ray from G
towards P in a private Mitsuba scene holding only H; so every shape Mitsuba can intersect
(meshes of any format, analytic spheres, …) can be a boundary, accelerated by Embree or
OptiX.
"""

from __future__ import annotations

import functools
import threading

import drjit as dr
import mitsuba as mi
import numpy as np

from ..numerics import owned, safe_div

#: Analytic Mitsuba shapes that enclose a volume.
CLOSED_ANALYTIC = ("Sphere",)


#: Mitsuba builds plugins on several loader threads at once; the load-time ray queries
#: (private scene construction, parity and distance tests) give wrong answers when two
#: threads run them concurrently (a campfire's tongues were reported outside their
#: boundaries under mi.load_file's parallel loading), so they run one at a time.
_LOAD_LOCK = threading.RLock()


def _serialized(method):
    @functools.wraps(method)
    def wrapper(*args, **kwargs):
        with _LOAD_LOCK:
            return method(*args, **kwargs)
    return wrapper


class BoundaryError(ValueError):
    """A boundary that is not a closed, orientable surface."""


class Boundary:
    """H: a Mitsuba shape in a private scene, with the queries the field needs."""

    def __init__(self, shape: mi.Shape, owner: str = "hypertexture"):
        if not isinstance(shape, mi.Shape):
            raise BoundaryError(f"{owner}: 'boundary' must be a nested shape (obj, ply, sphere,"
                                f" cube, …), got {type(shape).__name__}")
        if shape.class_name() in CLOSED_ANALYTIC:
            _check_sphere_radius(shape, owner)
        self.shape = shape                               # the user's shape, world space
        self.owner = owner                               # plugin name for messages
        with _LOAD_LOCK:
            self.scene = mi.load_dict({"type": "scene", "boundary": shape})  # private BVH
        bb = shape.bbox()
        self.bbox_min = np.array(bb.min, dtype=np.float64)  # H's bounds (numpy)
        self.bbox_max = np.array(bb.max, dtype=np.float64)
        # A sphere (Mitsuba's is always round: its box is a cube) is intersected in closed
        # form, which costs a fraction of a ray cast through the private scene
        self.sphere = None                                   # (centre, radius), opaque
        extent = self.bbox_max - self.bbox_min
        if shape.class_name() == "Sphere" and np.ptp(extent) <= 1e-6 * extent.max():
            centre = 0.5 * (self.bbox_min + self.bbox_max)
            self.sphere = (dr.opaque(mi.Point3f, [float(x) for x in centre]),
                           dr.opaque(mi.Float, 0.5 * float(extent.mean())))

    # -- ray queries (Dr.Jit, all lanes at once) -------------------------------------
    def exit_distance(self, origin, direction, active=True):
        """Distance from ``origin`` to the first hit of H along unit ``direction``;
        ``inf`` on lanes where the ray misses.  The pending kernel holds a raw pointer
        to the private scene: keep this Boundary alive until the result is evaluated
        (:meth:`Field.eval` evaluates at top level for its callers)."""
        if self.sphere is not None:
            return sphere_exit(origin, direction, *self.sphere)
        ray = mi.Ray3f(origin, direction)
        pi = self.scene.ray_intersect_preliminary(ray, coherent=False, active=active)
        return dr.select(pi.is_valid(), pi.t, dr.inf)

    def exit_distance_differentiable(self, origin, direction, active=True):
        """:meth:`exit_distance` whose derivative in ``origin`` and ``direction`` is that
        of the distance to the tangent plane at the hit: t = n·(R₀ − o) / n·d with the hit
        point R₀ and normal n held fixed, exact to first order wherever H is smooth at R.
        Used for ∇W (normals, Newton steps); not inside renders."""
        with dr.suspend_grad():
            ray = mi.Ray3f(dr.detach(origin), dr.detach(direction))
            si = self.scene.ray_intersect(ray, active)
            r0, n = mi.Point3f(si.p), mi.Vector3f(si.n)
            hit = si.is_valid()
        t = safe_div(dr.dot(n, r0 - origin), dr.dot(n, direction))
        return dr.select(hit, t, dr.inf)

    # -- checks at load time (numpy) -------------------------------------------------
    def describe(self) -> str:
        name = self.shape.class_name()
        sid = self.shape.id()
        return f"{name} '{sid}'" if sid else name

    def mesh_arrays(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(vertices (N, 3), faces (M, 3)) in world space, or None for analytic shapes."""
        if not self.shape.is_mesh():
            return None
        params = mi.traverse(self.shape)
        if "vertex_positions" not in params or "faces" not in params:
            return None
        v = np.array(params["vertex_positions"], dtype=np.float64).reshape(-1, 3)
        f = np.array(params["faces"], dtype=np.int64).reshape(-1, 3)
        return v, f

    @_serialized
    def check_closed(self) -> None:
        """Raise unless H is closed and orientable (watertight, consistently wound)."""
        arrays = self.mesh_arrays()
        if arrays is None:
            if self.shape.class_name() not in CLOSED_ANALYTIC:
                raise BoundaryError(
                    f"{self.owner}: 'boundary' {self.describe()} does not enclose a volume; "
                    f"use a closed mesh or one of {', '.join(CLOSED_ANALYTIC)}")
            return
        import trimesh
        v, f = arrays
        # Loaders split vertices at UV/normal seams: weld by position first.
        mesh = trimesh.Trimesh(v, f, process=True, validate=False)
        problems = []
        if not mesh.is_watertight:
            problems.append("it has open edges (not watertight)")
        if not mesh.is_winding_consistent:
            problems.append("its faces are not consistently oriented")
        if problems:
            raise BoundaryError(
                f"{self.owner}: 'boundary' {self.describe()} must be a closed, orientable "
                f"surface, but {' and '.join(problems)}; close the holes (e.g. trimesh's "
                "fill_holes) or use projection 'skin' for open meshes")

    @_serialized
    def contains(self, points: np.ndarray) -> np.ndarray:
        """Inside test by ray parity along three skew directions, majority vote."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        dirs = np.array([[0.5774, 0.5771, 0.5777], [-0.3, 0.9, -0.31622777],
                         [0.8, -0.36, 0.48]])
        votes = np.zeros(len(pts), dtype=np.int32)
        for d in dirs:
            votes += self._crossings(pts, d / np.linalg.norm(d)) % 2
        return votes >= 2

    @_serialized
    def min_distance_along_rays(self, points: np.ndarray, count: int = 26) -> np.ndarray:
        """The shortest distance to H along ``count`` fixed directions: an upper bound of
        the distance from each point to H, small (≈ 0) exactly for points on H."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        rng = np.random.default_rng(1)
        dirs = rng.normal(size=(count, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        best = np.full(len(pts), np.inf)
        o = to_points(pts)
        for d in dirs:
            t = self.exit_distance(o, mi.Vector3f(*(float(x) for x in d)))
            best = np.minimum(best, np.array(t, dtype=np.float64))
        return best

    def _crossings(self, pts: np.ndarray, d: np.ndarray, max_hits: int = 64) -> np.ndarray:
        o = to_points(pts)
        direction = mi.Vector3f(*(float(x) for x in d))
        count = np.zeros(len(pts), dtype=np.int32)
        active = np.ones(len(pts), dtype=bool)
        for _ in range(max_hits):
            ray = mi.Ray3f(o, direction)
            si = self.scene.ray_intersect_preliminary(ray, active=mi.Bool(active))
            hit = np.array(si.is_valid()) & active
            if not hit.any():
                break
            count += hit
            t = np.array(si.t)
            # Step past the hit; spawn offset relative to the scene's size.
            eps = 1e-5 * (1.0 + np.abs(self.bbox_max - self.bbox_min).max())
            o = o + direction * mi.Float(np.where(hit, t + eps, 0.0))
            active = hit
        return count


def sphere_exit(o, d, centre, radius):
    """First t > 0 with |o + t·d − centre| = radius (unit d), inf if none: the roots of
    t² + 2bt + c, b = d·(o − centre), c = |o − centre|² − radius², taken in the stable
    form q = −(b + sign(b)·√(b² − c)), roots q and c/q (no cancellation)."""
    oc = o - centre
    b = dr.dot(d, oc)
    c = dr.squared_norm(oc) - radius * radius
    disc = b * b - c
    q = -(b + dr.copysign(dr.safe_sqrt(disc), b))
    t0, t1 = q, c * dr.rcp(dr.select(q == 0, 1.0, q))
    near, far = dr.minimum(t0, t1), dr.maximum(t0, t1)
    t = dr.select(near > 0, near, dr.select(far > 0, far, dr.inf))
    return dr.select((disc >= 0) & (q != 0), t, dr.inf)


def ray_box(o, d, lo, hi):
    """Slab test of rays (o, d) against the box [lo, hi]: (hit, mint, maxt).

    Written out because ``mi.BoundingBox3f.ray_intersect`` is bound to one variant's
    ray type, and spectral variants share the box type with RGB ones."""
    # axis-parallel rays: a huge finite reciprocal, so a ray in a slab's plane gives
    # 0·1e30 = 0 and never 0·inf = NaN
    inv = dr.rcp(dr.select(dr.abs(d) < 1e-30, dr.copysign(1e-30, d), d))
    t0, t1 = (lo - o) * inv, (hi - o) * inv
    mint = dr.max(dr.minimum(t0, t1))
    maxt = dr.min(dr.maximum(t0, t1))
    return (maxt >= mint) & (maxt >= 0), mint, maxt


def ray_box_sphere(o, d, lo, hi, centre, radius):
    """The segment of rays (o, d) inside both the box [lo, hi] and the ball (centre,
    radius): (hit, mint, maxt), the slab test's interval cut by the sphere's (both are
    convex, so the intersection is one interval).  ``d`` need not be unit."""
    hit, mint, maxt = ray_box(o, d, lo, hi)
    oc = o - centre
    a = dr.squared_norm(d)
    b = dr.dot(d, oc)
    c = dr.squared_norm(oc) - radius * radius
    disc = b * b - a * c
    q = -(b + dr.copysign(dr.safe_sqrt(disc), b))        # stable roots q/a and c/q
    t0 = q * dr.rcp(dr.select(a > 0, a, 1.0))
    t1 = c * dr.rcp(dr.select(q == 0, 1.0, q))
    near, far = dr.minimum(t0, t1), dr.maximum(t0, t1)
    mint, maxt = dr.maximum(mint, near), dr.minimum(maxt, far)
    return hit & (disc >= 0) & (q != 0) & (maxt >= mint) & (maxt >= 0), mint, maxt


def box_corners(lo, hi) -> np.ndarray:
    """The 8 corners (8, 3) of the box [lo, hi] (numpy, in the dtype of lo and hi)."""
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                     for z in (lo[2], hi[2])])


def round_sphere(shape):
    """(centre, radius) of a Mitsuba ``sphere`` shape whose to_world is a similarity
    (a round sphere, not an ellipsoid), else None."""
    if shape.class_name() != "Sphere":
        return None
    m = np.array(mi.traverse(shape)["to_world"].matrix, dtype=np.float64).reshape(4, 4)
    a = m[:3, :3]
    gram = a.T @ a
    rho2 = float(gram[0, 0])
    if not np.allclose(gram, rho2 * np.eye(3), rtol=1e-5, atol=1e-9 * rho2):
        return None
    return m[:3, 3].copy(), float(np.sqrt(rho2))


@_serialized
def check_inside(boundary: Boundary, skeleton, owner: str = "hypertexture") -> None:
    """Every skeleton primitive strictly inside H (paper §2.1: "S is put strictly inside
    H"): points sampled on each primitive pass the parity test and sit at a positive
    distance from H."""
    pts, labels = skeleton.sample()
    inside = boundary.contains(pts)
    size = float(np.max(boundary.bbox_max - boundary.bbox_min))
    near = boundary.min_distance_along_rays(pts) < 1e-5 * max(size, 1e-6)
    bad = np.nonzero(~inside | near)[0]
    if len(bad):
        first = labels[bad[0]]
        where = "on" if near[bad[0]] and inside[bad[0]] else "outside"
        raise ValueError(f"{owner}: skeleton primitive {first} ({skeleton.source}) is not "
                         f"strictly inside the boundary {boundary.describe()}: a point of it "
                         f"at {np.round(pts[bad[0]], 4).tolist()} lies {where} H")


def to_points(a: np.ndarray):
    """(N, 3) numpy → mi.Point3f, in Dr.Jit's own memory (a numpy buffer's alignment
    would be compiled into the kernels that read it: another kernel per process)."""
    a = np.asarray(a, dtype=np.float32)
    return mi.Point3f(*(owned(mi.Float, a[:, k]) for k in range(3)))


def _check_sphere_radius(shape, owner: str) -> None:
    """A sphere given a radius <= 0 (Mitsuba folds the sign into its to_world, so a
    radius of -1 would silently be a sphere of radius 1): an error, not a silent fix."""
    params = mi.traverse(shape)
    if "to_world" not in params:
        return
    m = np.array(params["to_world"].matrix, dtype=np.float64).reshape(-1, 4, 4)[0][:3, :3]
    det = float(np.linalg.det(m))
    if not (det > 0 and np.isfinite(det)):
        radius = -abs(det) ** (1.0 / 3.0) if det < 0 else det
        raise BoundaryError(f"{owner}: the boundary sphere's 'radius' must be a positive "
                            f"finite length (its to_world must not mirror), got a radius "
                            f"of {radius:g}")
