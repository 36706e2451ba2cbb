r"""`SolidNoise`: the perturbation function Φ of the paper (§2.1) as a pure Dr.Jit function.

    Φ(p) = clamp(amplitude · F(q), −1, 1),     q = p ⊙ frequency + offset,

F the fractal (``_fractal``) of a normalised basis (``_perlin``, ``_worley``), |F| ≤ 1.
The offset is added in noise space, after the scaling, so animating it translates the
pattern by offset/frequency in world units whatever the octave count.
"""

from __future__ import annotations

import functools

import drjit as dr
import mitsuba as mi

from ._fractal import FRACTALS, fractal_sum, lipschitz_factor
from ._lattice import mix32, unit_interval
from ._perlin import PERLIN_LIPSCHITZ, perlin
from ..validation import parse_vector, rule_for, validate
from ._worley import WORLEY_FEATURES, WORLEY_LIPSCHITZ, worley

#: Accepted values of ``basis``.
BASES = ("perlin", "worley")

#: Most octaves a fractal may sum (beyond this float32 resolution is exhausted anyway).
MAX_OCTAVES = 16

#: Continuous parameters (their ranges are declared in :mod:`mi_hypertex.validation`):
#: frequency > 0 and gain > 0 keep the maths well defined; the upper bounds keep the
#: noise coordinates inside the range float32 resolves.
CONTINUOUS = ("frequency", "offset", "amplitude", "lacunarity", "gain")
#: name -> (size, lower bound, upper bound, lower bound excluded), read from the rules.
PARAM_RANGES = {n: (rule_for("noise", n).size, rule_for("noise", n).lo, rule_for("noise", n).hi,
                    rule_for("noise", n).lo_open) for n in CONTINUOUS}


def as_floats(name, value, size):
    return parse_vector(value, size, name, "noise")


class NoiseParams(dict):
    """The continuous parameters, as opaque width-1 Dr.Jit variables.

    Assigning ``params[name] = value`` validates the value, converts it to the variant's
    type (mi.Vector3f for frequency/offset, mi.Float otherwise; a JIT value, e.g. one with
    gradients enabled, is kept as it is) and makes it opaque, so new values never
    recompile a kernel.  Values changed in place (by ``mi.traverse``) are re-checked by
    :meth:`refresh`.
    """

    def __setitem__(self, name, value):
        if name not in CONTINUOUS:
            known = ", ".join(f"'{k}'" for k in CONTINUOUS)
            raise KeyError(f"noise: unknown parameter {name!r}; the parameters are {known}")
        size = rule_for("noise", name).size
        checked = validate("noise", name, value)
        kind = mi.Vector3f if size == 3 else mi.Float
        if not isinstance(value, kind):
            if dr.is_jit_v(value):
                value = kind(value)
            else:
                value = dr.opaque(kind, checked)
        dr.make_opaque(value)
        super().__setitem__(name, value)

    def refresh(self) -> None:
        """Validate and make opaque again every value (after in-place changes)."""
        for name, value in list(self.items()):
            self[name] = value


class _Discrete:
    """A validated discrete option: changing it changes the traced code, by design."""

    def __init__(self, check):
        self.check = check

    def __set_name__(self, owner, name):
        self.name, self.slot = name, "_discrete_" + name

    def __get__(self, obj, owner=None):
        return self if obj is None else getattr(obj, self.slot)

    def __set__(self, obj, value):
        setattr(obj, self.slot, self.check(self.name, value))


class SolidNoise:
    r"""Solid noise Φ: R³ → [−1, 1] with analytic gradient and a proven Lipschitz bound.

    Φ(p) = clamp(amplitude · F(p ⊙ frequency + offset), −1, 1), where F is

    - ``basis='perlin'``: gradient noise, quintic fade, unit gradients from the lattice
      hash, scaled by 2/√3 (|n| ≤ √3/2 is proven, so F ∈ [−1, 1]; a final clamp absorbs
      float rounding).  Lipschitz 53/(4√3) ≈ 7.65 per noise unit.
    - ``basis='worley'``: one feature point per cell (jitter ¼, the largest for which the
      27-cell search is exact), ``worley_feature='f1'``: clamp(2·F1 − 1), Lipschitz 2;
      ``'f2_minus_f1'``: clamp(2·(F2 − F1) − 1), Lipschitz 4 (distances in cell units).

    combined by ``fractal``: ``none`` (one octave), ``fbm`` Σgᵒnₒ/Σgᵒ, ``turbulence``
    2t − 1 with t = Σgᵒ|nₒ|/Σgᵒ, ``squared_turbulence`` 2t² − 1 (octave o at lacunarityᵒ·q
    plus a fixed shift, with its own hash key).  The derivations are in the module
    docstrings of ``_perlin``, ``_worley`` and ``_fractal``.

    Discrete options (``basis``, ``fractal``, ``octaves``, ``worley_feature``) are Python
    values that select the traced code.  The continuous ones live in :attr:`params`
    (opaque mi.Vector3f / mi.Float of width 1) and :attr:`seed` (opaque mi.UInt32): new
    values never recompile, and Φ is differentiable (Dr.Jit AD) in them and in p.

    Ranges: octaves ∈ [1, 16]; lacunarity ∈ [1, 16]; gain ∈ (0, 1]; frequency ∈ (0, 1e4]
    per axis; offset ∈ [−1e6, 1e6] per axis; amplitude ∈ [−1e3, 1e3] (negative inverts);
    seed ∈ [0, 2³² − 1].  Violations raise ValueError naming the parameter.

    Usage::

        n = SolidNoise(basis='perlin', fractal='fbm', octaves=5, frequency=(4, 4, 1))
        phi = n.eval(si.p)                     # mi.Float in [-1, 1]
        phi, grad = n.eval_grad(si.p)          # grad: mi.Vector3f, dΦ/dp
        n.params['offset'] = mi.Vector3f(0, 0, t)   # animate, no recompile
        step = 1.0 / n.lipschitz_bound()       # safe ray-marching
    """

    basis = _Discrete(lambda name, v: validate("noise", name, v))
    fractal = _Discrete(lambda name, v: validate("noise", name, v))
    octaves = _Discrete(lambda name, v: validate("noise", name, v))
    worley_feature = _Discrete(lambda name, v: validate("noise", name, v))

    def __init__(self, basis: str = "perlin", fractal: str = "fbm", octaves: int = 4,
                 lacunarity=2.0, gain=0.5, frequency=1.0, offset=0.0, amplitude=1.0,
                 seed=0, worley_feature: str = "f1"):
        self.basis = basis                    # 'perlin' | 'worley'
        self.fractal = fractal                # 'none' | 'fbm' | 'turbulence' | 'squared_turbulence'
        self.octaves = octaves                # octaves summed (1 with fractal='none')
        self.worley_feature = worley_feature  # 'f1' | 'f2_minus_f1' (worley only)
        self.params = NoiseParams()           # continuous, opaque, differentiable
        for name, value in (("frequency", frequency), ("offset", offset),
                            ("amplitude", amplitude), ("lacunarity", lacunarity),
                            ("gain", gain)):
            self.params[name] = value
        self.seed = seed                      # opaque mi.UInt32

    # ---------------------------------------------------------------- evaluation

    def eval(self, p):
        """Φ(p) ∈ [−1, 1] (mi.Float) at points ``p`` (mi.Point3f of any width)."""
        return self._evaluate(p, with_grad=False)[0]

    def eval_grad(self, p):
        """(Φ(p), ∇Φ(p)): the analytic spatial gradient (mi.Vector3f), 0 where clamped."""
        return self._evaluate(p, with_grad=True)

    def _evaluate(self, p, with_grad: bool):
        prm = self.params
        frequency, amplitude = mi.Vector3f(prm["frequency"]), mi.Float(prm["amplitude"])
        q = mi.Vector3f(p) * frequency + mi.Vector3f(prm["offset"])
        raw, dq = fractal_sum(self._basis(), q, self.seed, self.fractal, self.octaves,
                              mi.Float(prm["lacunarity"]), mi.Float(prm["gain"]),
                              with_grad)
        scaled = amplitude * raw
        value = dr.clip(scaled, -1.0, 1.0)
        if not with_grad:
            return value, None
        # dΦ/dp = amplitude · frequency ⊙ dF/dq where the clamp is inactive.
        grad = dr.select((scaled > -1.0) & (scaled < 1.0),
                         (amplitude * frequency) * dq, mi.Vector3f(0.0))
        return value, grad

    def _basis(self):
        if self.basis == "perlin":
            return perlin
        return functools.partial(worley, feature=self.worley_feature)

    # ---------------------------------------------------------------- bounds

    def lipschitz_bound(self) -> float:
        r"""Proven upper bound of |∇Φ| for the current parameter values (a Python float).

        L = |amplitude| · max_i |frequency_i| · L_basis · M · Σ_o gainᵒ lacunarityᵒ / Σ_o gainᵒ

        - chain rule through q = p ⊙ f + o: |∇_p| ≤ max_i |f_i| · |∇_q|; the final clamp
          and the ±2²² coordinate clamp are 1-Lipschitz;
        - L_basis: Perlin 53/(4√3) ≈ 7.65 (fade-derivative and gradient terms bounded
          separately, see ``_perlin``), Worley F1: 2, F2 − F1: 4 (F1, F2 are 1-Lipschitz,
          doubled by 2F − 1, see ``_worley``);
        - octave o is n(lacunarityᵒ q) weighted gainᵒ/Σgain, so it adds
          lacunarityᵒ·gainᵒ/Σgain times L_basis (triangle inequality);
        - M = 1 for none/fbm, 2 for turbulence (2t − 1), 4 for squared turbulence
          (∇(2t² − 1) = 4t∇t with t ≤ 1).
        """
        frequency = max(abs(v) for v in as_floats("frequency", self.params["frequency"], 3))
        amplitude = abs(as_floats("amplitude", self.params["amplitude"], 1)[0])
        lacunarity = as_floats("lacunarity", self.params["lacunarity"], 1)[0]
        gain = as_floats("gain", self.params["gain"], 1)[0]
        basis = (PERLIN_LIPSCHITZ if self.basis == "perlin"
                 else WORLEY_LIPSCHITZ[self.worley_feature])
        return amplitude * frequency * basis * lipschitz_factor(
            self.fractal, self.octaves, lacunarity, gain)

    def value_bound(self) -> float:
        """Proven bound of |Φ|: min(1, |amplitude|), since |F| ≤ 1."""
        return min(1.0, abs(as_floats("amplitude", self.params["amplitude"], 1)[0]))

    def sample_mean(self, count: int = 1 << 14) -> float:
        """Estimate of the mean of Φ: its average at ``count`` hashed points covering 256
        noise cells per axis (the noise is stationary, so the place does not matter)."""
        with dr.suspend_grad():
            index = dr.arange(mi.UInt32, count)
            u = [unit_interval(mix32(index * 3 + k + 0x5BD1E995) >> 8, 24) for k in range(3)]
            frequency = as_floats("frequency", self.params["frequency"], 3)
            p = mi.Point3f(*[256.0 * u[i] / frequency[i] for i in range(3)])
            return float(dr.mean(self.eval(p))[0])

    # ---------------------------------------------------------------- state

    @property
    def seed(self):
        """The hash seed, an opaque mi.UInt32 of width 1 (a new seed never recompiles)."""
        return self._seed

    @seed.setter
    def seed(self, value):
        checked = validate("noise", "seed", value)
        if dr.is_jit_v(value):
            value = value if isinstance(value, mi.UInt32) else mi.UInt32(value)
            dr.make_opaque(value)
        else:
            value = dr.opaque(mi.UInt32, checked)
        self._seed = value

    def refresh(self) -> None:
        """Re-validate and make opaque every continuous value (after in-place edits)."""
        self.params.refresh()
        self.seed = self._seed

    def __repr__(self) -> str:
        def show(v):
            values = as_floats("", v, 3 if isinstance(v, mi.Vector3f) else 1)
            return f"{values[0]:g}" if len(values) == 1 else \
                "(" + ", ".join(f"{x:g}" for x in values) + ")"
        lines = [f"basis = '{self.basis}'", f"fractal = '{self.fractal}'",
                 f"octaves = {self.octaves}"]
        if self.basis == "worley":
            lines.append(f"worley_feature = '{self.worley_feature}'")
        lines += [f"{k} = {show(v)}" for k, v in self.params.items()]
        lines.append(f"seed = {int(self.seed[0])}")
        return "SolidNoise[\n  " + ",\n  ".join(lines) + "\n]"
