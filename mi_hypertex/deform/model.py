"""`ParticleDeformation`: the whole deformation model of the paper's §3 as one object —
particles in H, per-particle stiffness, forces, time stepping with a cache of simulated
frames, and the inverse deformation Ω⁻¹ the field calls.

Two modes: ``spring`` (every particle hangs on a spring at its rest position; Ω moves the
object, Fig. 9, 11, 12 left) and ``burning`` (no springs, particles pushed away from the
skeleton; only the perturbation is deformed, Fig. 12 right).
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..numerics import opaque_vector
from ..validation import LIMIT, parse_vector, validate
from .baked import BakedInverse, default_pitch
from .dynamics import SCHEMES, advance, energy, substep_count
from .forces import Forces
from .inverse import ParticleGrid
from .particles import MODULATIONS, modulated_stiffness, seed_particles, skeleton_distance

MODES = ("spring", "burning")

#: How renders evaluate Ω⁻¹: trilinear on a lattice baked per time change, or the kernel
#: sum over the particles of the 27 voxels around each sample (the paper's way).
LOOKUPS = ("baked", "particles")

#: The kind of this model's rules in :mod:`mi_hypertex.validation`.
KIND = "particle_deformation"

#: Continuous parameters: name -> (default, size, lower bound, lower bound open); the
#: ranges that are checked are the rules in :mod:`mi_hypertex.validation`.
PARAMS = {
    "mass": (1.0, 1, 0.0, True),
    "stiffness": (50.0, 1, 0.0, True),
    "stiffness_axis": (None, 1, 0.0, True),     # default: 100 × stiffness
    "friction": (1.0, 1, 0.0, False),
    "gravity": ((0.0, 0.0, 0.0), 3, None, False),
    "force": ((0.0, 0.0, 0.0), 3, None, False),
    "wind_strength": (0.0, 1, 0.0, False),
    "wind_frequency": (0.5, 1, 0.0, True),
    "wind_rate": (0.5, 1, 0.0, False),
    "wind_direction": ((1.0, 0.0, 0.0), 3, None, False),
    "burn_strength": (1.0, 1, 0.0, False),
    "cutoff": (None, 1, 0.0, True),             # default: 2 × spacing
    "time": (0.0, 1, 0.0, False),
}

#: Most frames one time change may simulate (a typo like time = 1e4 fails fast, before
#: minutes of stepping: each frame is at least one kernel launch).  Animations stepping
#: frame by frame reuse the cache and never come near it.
MAX_FRAMES = 20_000

#: Most particle substeps (frames × substeps per frame × particles) one time change may
#: simulate: a stiff explicit scheme or a tiny spacing is refused before it runs.
MAX_PARTICLE_STEPS = 5e9

#: Memory the cache of simulated frames may use before it keeps every other frame.
CACHE_BYTES = 256 << 20


class ParticleDeformation:
    """The deformation model; :meth:`bind` attaches it to a boundary and skeleton.

    ``params`` holds the continuous values (opaque mi.Float / mi.Vector3f of width 1):
    changing them never recompiles; :meth:`refresh` re-validates them after in-place
    edits and moves the simulation to ``params['time']``.  Discrete options (``mode``,
    ``scheme``, ``modulation``, ``spacing``, ``fps``, ``substeps``, ``max_substeps``,
    ``wind_seed``) are Python values.

    Usage::

        d = ParticleDeformation(stiffness=40, wind_strength=3, modulation='exponential')
        d.bind(boundary, primitives)          # seeds particles, simulates to 'time'
        d.params['time'] = mi.Float(1.5); d.refresh()
        p0 = d.inverse(p)                      # Ω⁻¹(p), for the field
    """

    def __init__(self, mode="spring", scheme="exact", modulation="none", spacing=None,
                 fps=24.0, substeps=1, max_substeps=100_000, wind_seed=0,
                 lookup="baked", bake_pitch=None, owner="particle_deformation", **values):
        self.owner = owner
        unknown = set(values) - set(PARAMS)
        if unknown:
            raise ValueError(f"{owner}: unknown parameter(s) {', '.join(sorted(unknown))}")
        def check(name, value):
            return validate(KIND, name, value, owner)
        self.mode = check("mode", mode)
        self.scheme = check("scheme", scheme)
        self.modulation = check("modulation", modulation)
        self.lookup = check("lookup", lookup)
        self.bake_pitch = None if bake_pitch is None else check("bake_pitch", bake_pitch)
        self.spacing = None if spacing is None else check("spacing", spacing)  # None: H's box
        self.fps = check("fps", fps)
        self.substeps = check("substeps", substeps)
        self.max_substeps = check("max_substeps", max_substeps)
        self.wind_seed = check("wind_seed", wind_seed)
        self._given = dict(values)                  # resolved at bind (spacing-relative)
        self.params = {}
        for name, (default, size, _, _) in PARAMS.items():
            value = values.get(name, default)
            if value is None:
                value = 100.0 * float(values.get("stiffness", 50.0)) \
                    if name == "stiffness_axis" else 1.0           # cutoff: set at bind
            self.params[name] = _opaque(size, value)
        self.validate()
        self.bound = False
        self.skin = None             # the texel skin it deforms (bind_skin), or None

    # -- binding ----------------------------------------------------------------------
    def bind(self, boundary, primitives, support=None) -> None:
        """Seed the particles in H (``boundary``; or in ``support``, see
        :func:`~.particles.perturbed_support`), measure their distance to the skeleton
        (``primitives``, a field.projection.Primitives) and simulate to ``time``."""
        if self.bound:
            raise ValueError(f"{self.owner}: this deformation is already bound to a medium;"
                             " give each medium its own <texture name=\"deformation\">")
        extent = float(np.max(boundary.bbox_max - boundary.bbox_min))
        if self.spacing is None:
            self.spacing = extent / 12.0
        if self._given.get("cutoff") is None:
            self.params["cutoff"] = _opaque(1, 2.0 * self.spacing)
        self.rest, self.grid_count, self.faces = seed_particles(boundary, self.spacing,
                                                                self.owner, support)
        self.boundary = boundary
        rest = mi.Point3d(*(np.ascontiguousarray(self.rest[:, k]) for k in range(3)))
        dist = skeleton_distance(primitives, self.rest)
        self.distance = dist                              # to the skeleton (numpy)
        # u = distance / the largest one inside H (vertices included), clipped to 1:
        # the fur beyond H is as soft as H's extremities
        in_h = boundary.contains(self.rest)
        in_h[self.grid_count:] = True
        reach = float(dist[in_h].max()) if in_h.any() else float(dist.max())
        outward = None
        if self.mode == "burning":
            g, _ = primitives.closest(mi.Point3f(rest))
            away = rest - mi.Point3d(g)
            fallback = mi.Vector3d(0.0, 0.0, 1.0)
            norm = dr.norm(away)
            outward = dr.select(norm > 1e-12 * extent, away / dr.maximum(norm, 1e-300),
                                fallback)
            dr.eval(outward)
        self._finish_bind(np.minimum(dist / max(reach, 1e-30), 1.0), outward)

    def bind_skin(self, skin) -> None:
        """Seed the particles in the texel skin ``skin`` (a geometry.skin.Skin) and its
        vertex columns, with u = h/h_top (rooted at H, soft at the tips) and the
        interpolated normal as outward direction (:mod:`.skin`); simulate to ``time``.
        In ``spring`` mode every new lattice of Ω⁻¹ is checked not to fold the skin."""
        from .skin import default_spacing, skin_particles
        if self.bound:
            raise ValueError(f"{self.owner}: this deformation is already bound to a medium;"
                             " give each medium its own <texture name=\"deformation\">")
        if self.moves_object and self.lookup != "baked":
            raise ValueError(f"{self.owner}: 'lookup' must be 'baked' inside projection "
                             f"'skin' (got '{self.lookup}'): the fold check of the deformed "
                             "skin is proved on the baked lattice renders read")
        if self.spacing is None:
            self.spacing = default_spacing(skin)
        if self._given.get("cutoff") is None:
            self.params["cutoff"] = _opaque(1, 2.0 * self.spacing)
        parts = skin_particles(skin, self.spacing, float(self.params["cutoff"][0]),
                               self.owner)
        self.rest, self.grid_count, self.faces = parts.rest, parts.grid_count, parts.faces
        self.boundary, self.skin = None, skin
        self.distance = parts.height                      # height above H (numpy)
        outward = None
        if self.mode == "burning":
            outward = mi.Vector3d(*(np.ascontiguousarray(parts.outward[:, k])
                                    for k in range(3)))
        self._finish_bind(parts.u, outward)

    def _finish_bind(self, u, outward) -> None:
        """Stiffness coordinate u ∈ [0, 1] (numpy), outward directions (burning) and
        the first simulation, for either kind of binding."""
        n = len(self.rest)
        self.rest_d = mi.Point3d(*(np.ascontiguousarray(self.rest[:, k]) for k in range(3)))
        self.u_norm = mi.Float64(np.ascontiguousarray(u, dtype=np.float64))
        self._outward = outward
        self.grid = ParticleGrid(float(self.params["cutoff"][0]))
        self.baked = None
        self.count = n
        self.bound = True
        self._key = None
        self.forces = None
        self.refresh()

    # -- parameters -------------------------------------------------------------------
    def validate(self) -> None:
        """Check every continuous value (ValueError naming the parameter)."""
        for name in PARAMS:
            validate(KIND, name, self.params[name], self.owner)

    def refresh(self, lookup: bool = True) -> None:
        """After values changed: validate, make opaque, drop stale simulated frames and
        move the simulation to ``time`` (a change of time alone reuses the cache), then
        rebuild Ω⁻¹'s grid (``lookup``; else when first needed, at top level)."""
        for name, (_, size, _, _) in PARAMS.items():
            value = self.params[name]
            if not isinstance(value, mi.Vector3f if size == 3 else mi.Float):
                value = _opaque(size, _floats(value, size))
            dr.make_opaque(value)
            self.params[name] = value
        self.validate()
        if not self.bound:
            return
        key = tuple((k, tuple(_floats(v, PARAMS[k][1]))) for k, v in self.params.items()
                    if k != "time")
        if key != self._key:
            self._restart()
            self._key = key
        self._simulate_to(float(self.params["time"][0]))
        if lookup:          # now, not lazily inside a render's symbolic loop
            self._ensure_lookup()

    def set_fps(self, fps: float) -> None:
        """A new frame rate (a new time step: the simulated frames are dropped)."""
        self.fps = validate(KIND, "fps", fps, self.owner)
        if self.bound:
            self._key = None
            self.refresh()

    def set_time(self, t: float, lookup: bool = True) -> None:
        """Move the simulation to time ``t`` (as setting ``params['time']``); with
        ``lookup=False`` Ω⁻¹'s grid waits until needed, so stepping through frames to
        read positions costs only the steps."""
        self.params["time"] = dr.opaque(mi.Float, float(t))
        self.refresh(lookup)

    # -- simulation -------------------------------------------------------------------
    def _restart(self) -> None:
        prm = self.params
        n = self.count
        if self.mode == "spring":
            k = modulated_stiffness(self.u_norm, mi.Float64(prm["stiffness"]),
                                    mi.Float64(prm["stiffness_axis"]), self.modulation)
        else:
            k = dr.zeros(mi.Float64, n)           # burning: no springs
        self.stiffness = k
        self.omega2 = k / mi.Float64(prm["mass"])
        dr.eval(self.stiffness, self.omega2)
        w2 = np.array(self.omega2)
        self.gamma = dr.opaque(mi.Float64, float(prm["friction"][0]) / float(prm["mass"][0]))
        self.frame_substeps = substep_count(
            self.scheme, 1.0 / self.fps, float(w2.min()), float(w2.max()),
            float(self.gamma[0]), self.substeps, self.max_substeps, self.owner)
        wind = float(prm["wind_strength"][0]) != 0.0
        if self.forces is None or (self.forces.channels is not None) != wind:
            self.forces = Forces(prm, wind, self.wind_seed, self._outward)
        zero = dr.zeros(mi.Vector3d, n)
        self.cache = {0: (zero, zero)}            # frame index -> (u, v)
        radius = float(prm["cutoff"][0])
        if radius != float(self.grid.radius[0]):
            self.grid = ParticleGrid(radius)

    def _simulate_to(self, t: float) -> None:
        dt = 1.0 / self.fps
        frame = int(math.floor(t * self.fps + 1e-6))
        start = max(f for f in self.cache if f <= frame)
        if frame - start > MAX_FRAMES:
            raise ValueError(f"{self.owner}: 'time' {t:g} s needs {frame - start} more "
                             f"frames at {self.fps:g} fps (at most {MAX_FRAMES} per change: "
                             "move the time forward in smaller changes or lower 'fps')")
        work = float(frame - start) * self.frame_substeps * self.count
        if work > MAX_PARTICLE_STEPS:
            raise ValueError(f"{self.owner}: 'time' {t:g} s needs {frame - start} frames × "
                             f"{self.frame_substeps} substeps × {self.count} particles = "
                             f"{work:.3g} particle steps (at most {MAX_PARTICLE_STEPS:g} per "
                             "change): lower 'time', 'fps', 'substeps' or 'stiffness', or "
                             "raise 'spacing'")
        u, v = self.cache[start]
        for f in range(start, frame):
            u, v = self._advance(u, v, f * dt, dt, self.frame_substeps)
            self._store(f + 1, u, v)
        rest_of = t - frame * dt
        if rest_of > 1e-6 * dt:
            n = max(1, math.ceil(self.frame_substeps * rest_of / dt))
            u, v = self._advance(u, v, frame * dt, rest_of, n)
        self.u, self.v, self.time = u, v, t
        self._lookup_time = None          # Ω⁻¹'s grid is rebuilt when first needed

    def _ensure_lookup(self) -> None:
        """Rebuild the voxel grid (and the baked lattice) for the current time."""
        if self._lookup_time == self.time:
            return
        if dr.flag(dr.JitFlag.SymbolicScope):
            raise RuntimeError(f"{self.owner}: the grid of Ω⁻¹ is out of date inside a "
                               "kernel; call refresh() (or set_time) before rendering")
        u = self.u
        x = self.rest_d + u
        self.grid.build(mi.Point3f(x), mi.Vector3f(-u))
        self._lookup_time = self.time
        if self.lookup == "baked":
            pitch = self.bake_pitch or default_pitch(float(self.grid.radius[0]))
            if self.baked is None or self.baked.pitch != pitch:
                self.baked = BakedInverse(pitch)
            self.baked.bake(self.grid)
        self._check_folds()

    def check_folds(self) -> None:
        """In a skin (``spring`` mode): raise SkinFoldError if Ω⁻¹ folds the skin at the
        current time (:func:`.skin.check_skin_folds`; also after the skin's prisms grew).
        Nothing to check for a skeleton field, or in ``burning`` mode (H does not move)."""
        if self._lookup_time != self.time:
            self._ensure_lookup()          # rebuilds Ω⁻¹ and checks it
        else:
            self._check_folds()

    def _check_folds(self) -> None:
        if self.skin is None or not self.moves_object:
            return
        from .skin import check_skin_folds
        try:
            check_skin_folds(self)
        except ValueError:
            self._lookup_time = None      # still wrong next time: check again
            raise

    def _advance(self, u, v, t0, dt, n):
        u, v = advance(self.scheme, u, v, self.rest_d, self.omega2, self.gamma, self.forces,
                       dr.opaque(mi.Float64, t0), dr.opaque(mi.Float64, dt),
                       dr.opaque(mi.UInt32, n))
        dr.eval(u, v)
        return u, v

    def _store(self, frame, u, v) -> None:
        self.cache[frame] = (u, v)
        if len(self.cache) * self.count * 48 > CACHE_BYTES:   # keep every other frame
            keys = sorted(self.cache)
            for f in keys[1:-1:2]:
                del self.cache[f]

    # -- what the field and the tools read --------------------------------------------
    @property
    def moves_object(self) -> bool:
        """Whether Ω⁻¹ applies to the sample point (``spring``) or only to the point
        where Φ is evaluated (``burning``)."""
        return self.mode == "spring"

    def inverse(self, p, active=True):
        """Ω⁻¹(p) at points ``p`` (mi.Point3f)."""
        return mi.Point3f(p) + self.displacement(p, active)

    def displacement(self, p, active=True):
        """Ω⁻¹(p) − p, through the baked lattice or the particles (``lookup``)."""
        self._ensure_lookup()
        source = self.baked if self.lookup == "baked" else self.grid
        return source.displacement(p, active)

    def bound_margin(self) -> float:
        """Proved bound of |Ω⁻¹(P) − P| over space (0 in burning mode, where the object's
        support does not move)."""
        self._ensure_lookup()
        return self.grid.max_displacement if self.moves_object else 0.0

    def inverse_offset_range(self):
        """Per-axis (lo, hi) (numpy) with Ω⁻¹(P) − P ∈ [lo, hi] for every P, in both
        modes: [min(0, minᵢ dᵢₖ), max(0, maxᵢ dᵢₖ)] (the proof of :meth:`deformed_bounds`).
        The majorant grid bounds W or Φ on boxes shifted by it."""
        self._ensure_lookup()
        d_lo, d_hi = self.grid.displacement_range
        return np.minimum(d_lo, 0.0), np.maximum(d_hi, 0.0)

    def deformed_bounds(self, lo, hi):
        """The box of Ω(B) for the box B = [lo, hi] of the undeformed support.  W > 0 at
        P needs Ω⁻¹(P) = P + δ(P) ∈ B, and each component δₖ(P) is s·(a convex
        combination of the dᵢₖ) with s ∈ [0, 1], so δₖ ∈ [min(0, minᵢ dᵢₖ),
        max(0, maxᵢ dᵢₖ)]: P ∈ [lo − max(0, max d), hi − min(0, min d)] (proved; the
        same bound holds for the baked lattice, whose values are such δ).  Burning mode
        leaves B as it is."""
        if not self.moves_object:
            return lo, hi
        self._ensure_lookup()
        d_lo, d_hi = self.grid.displacement_range
        return lo - np.maximum(d_hi, 0.0), hi - np.minimum(d_lo, 0.0)

    def positions(self) -> np.ndarray:
        """Current particle positions xᵢ(t), (N, 3) float64."""
        return self.rest + np.array(self.u, dtype=np.float64).T

    def stiffness_array(self) -> np.ndarray:
        return np.array(self.stiffness, dtype=np.float64)

    def energy(self) -> float:
        """Σ ½(|v|² + ω²|u|²): mechanical energy per unit mass (springs + motion)."""
        return energy(self.u, self.v, self.omega2)

    def deformed_mesh(self):
        """(vertices (V, 3), faces (F, 3)) of Ω(H): H's vertex particles at xᵢ(t), or
        None for an analytic boundary."""
        if self.faces is None:
            return None
        return self.positions()[self.grid_count:], self.faces - self.grid_count

    def __repr__(self) -> str:
        vals = {k: _floats(v, PARAMS[k][1]) for k, v in self.params.items()}
        shown = ", ".join(f"{k}={v[0]:g}" if len(v) == 1 else
                          f"{k}=({', '.join(f'{x:g}' for x in v)})" for k, v in vals.items())
        return (f"ParticleDeformation[mode={self.mode}, scheme={self.scheme}, "
                f"modulation={self.modulation}, lookup={self.lookup}, particles={getattr(self, 'count', 0)}, "
                f"spacing={self.spacing}, fps={self.fps:g}, {shown}]")


def _floats(value, size, name="value", owner=KIND) -> list[float]:
    return parse_vector(value, size, name, owner)


def _opaque(size, value):
    if size == 3:
        return opaque_vector(_floats(value, 3))
    return dr.opaque(mi.Float, float(_floats(value, 1)[0]))
