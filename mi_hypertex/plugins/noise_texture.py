"""The ``noise`` texture plugin: :class:`~mi_hypertex.noise.SolidNoise` at ``si.p``."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..noise import SolidNoise
from ..validation import validate

#: Continuous parameters exposed (differentiable) by ``traverse``.
_PARAMS = ("frequency", "offset", "amplitude", "lacunarity", "gain")


class NoiseTexture(mi.Texture):
    r"""
    .. _texture-noise:

    Solid noise (:monosp:`noise`)
    -----------------------------

    .. pluginparameters::

     * - basis
       - |string|
       - ``perlin`` (gradient noise, default) or ``worley`` (cellular noise).
     * - fractal
       - |string|
       - ``none``, ``fbm`` (default), ``turbulence`` or ``squared_turbulence``.
     * - octaves
       - |int|
       - Octaves summed by the fractal, in [1, 16] (default: 4; unused with ``none``).
     * - lacunarity
       - |float|
       - Frequency ratio of consecutive octaves, in [1, 16] (default: 2).
       - |exposed|, |differentiable|
     * - gain
       - |float|
       - Amplitude ratio of consecutive octaves, in (0, 1] (default: 0.5).
       - |exposed|, |differentiable|
     * - frequency
       - |float| or |vector|
       - Noise cells per world unit, one value or per axis (a vector, a list or an
         ``'x, y, z'`` string), each in (0, 1e4] (default: 1).
       - |exposed|, |differentiable|
     * - offset
       - |vector|
       - Translation in noise space, added after the frequency scaling; animate it for a
         time-dependent Φ (default: 0). Each axis in [-1e6, 1e6].
       - |exposed|, |differentiable|
     * - amplitude
       - |float|
       - Scale applied before the final clamp to [-1, 1], in [-1e3, 1e3] (default: 1).
       - |exposed|, |differentiable|
     * - seed
       - |int|
       - Hash seed in [0, 2^32 - 1] (default: 0). Exposed (not differentiable): an
         opaque value, so a new seed does not recompile.
     * - worley_feature
       - |string|
       - ``f1`` (default) or ``f2_minus_f1``; read but unused for ``perlin``.
     * - remap
       - |bool|
       - Return (Φ + 1)/2 ∈ [0, 1] instead of Φ ∈ [-1, 1] (default: false). Turn it on
         where the texture is a colour or an albedo, which must not be negative.

    The value is Φ(p) = clamp(amplitude · F(p ⊙ frequency + offset), -1, 1) at the
    interaction's position ``si.p`` (world space), the same grey value in every channel.
    F, the normalised fractal, is always in [-1, 1]:

    - ``perlin``: unit-gradient noise scaled by 2/√3 (its proven maximum is √3/2).
    - ``worley``: ``f1`` gives 2·F1 − 1, ``f2_minus_f1`` gives 2·(F2 − F1) − 1, distances
      in cell units, clamped to [-1, 1] (only near cell corners, where F > 1).
    - ``fbm``: Σ gainᵒ nₒ / Σ gainᵒ; ``turbulence``: 2t − 1 with t = Σ gainᵒ |nₒ| / Σ gainᵒ;
      ``squared_turbulence``: 2t² − 1; ``none``: one octave.

    The plugin exposes its :class:`~mi_hypertex.noise.SolidNoise` as ``.noise``: other
    plugins (the ``hypertexture`` medium) call ``tex.noise.eval(p)`` and
    ``tex.noise.eval_grad(p)``, and read ``tex.noise.lipschitz_bound()``. ``eval_1_grad``
    returns the gradient projected on ``si.dp_du`` and ``si.dp_dv``, so the texture also
    drives a ``bumpmap``. ``mean()`` is a sample estimate (16384 points), ``max()`` the
    proven bound min(1, |amplitude|) (remapped if ``remap``).

    .. tabs::

        .. code-tab:: xml

            <texture type="noise">
                <string name="basis" value="perlin"/>
                <string name="fractal" value="turbulence"/>
                <integer name="octaves" value="5"/>
                <vector name="frequency" x="4" y="4" z="1"/>
                <vector name="offset" x="0" y="0" z="0.5"/>
                <boolean name="remap" value="true"/>
            </texture>

        .. code-tab:: python

            'type': 'noise',
            'basis': 'perlin',
            'fractal': 'turbulence',
            'octaves': 5,
            'frequency': [4, 4, 1],
            'offset': [0, 0, 0.5],
            'remap': True
    """

    #: Its parameters' rules in mi_hypertex.validation (used by check_traversed).
    VALIDATION_KIND = "noise"

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.noise, self.remap = read_noise(props, remap=False)
        self._mean = None                         # cached estimate of mean()

    # ------------------------------------------------------------ evaluation

    def _value(self, si):
        phi = self.noise.eval(si.p)
        return 0.5 * phi + 0.5 if self.remap else phi

    def eval(self, si, active=True):
        return mi.UnpolarizedSpectrum(self._value(si))

    def eval_1(self, si, active=True):
        return self._value(si)

    def eval_3(self, si, active=True):
        return mi.Color3f(self._value(si))

    def eval_1_grad(self, si, active=True):
        # A solid texture's UV gradient: the chain rule through p(u, v).
        _, grad = self.noise.eval_grad(si.p)
        if self.remap:
            grad = 0.5 * grad
        return mi.Vector2f(dr.dot(grad, si.dp_du), dr.dot(grad, si.dp_dv))

    def mean(self):
        if self._mean is None:
            self._mean = self.noise.sample_mean()
        return 0.5 * self._mean + 0.5 if self.remap else self._mean

    def max(self):
        bound = self.noise.value_bound()
        return 0.5 * bound + 0.5 if self.remap else bound

    def is_spatially_varying(self):
        return True

    # ------------------------------------------------------------ parameters

    def traverse(self, callback):
        traverse_noise(self.noise, callback)

    def parameters_changed(self, keys=[]):
        # mi.traverse wrote the new values in place: check them, make them opaque again.
        self.noise.refresh()
        self._mean = None

    def to_string(self):
        inner = repr(self.noise).replace("\n", "\n  ")
        return f"NoiseTexture[\n  remap = {self.remap},\n  noise = {inner}\n]"


def read_noise(props: mi.Properties, remap: bool):
    """The :class:`SolidNoise` and the ``remap`` flag of a ``noise``/``noise_volume``
    plugin's properties (``remap`` is the default of that flag)."""
    # Read every property before validating, so that a typo is reported by Mitsuba
    # ("unreferenced property") rather than hidden behind a range error.
    values = {
        "basis": props.get("basis", "perlin"),
        "fractal": props.get("fractal", "fbm"),
        "octaves": props.get("octaves", 4),
        "lacunarity": props.get("lacunarity", 2.0),
        "gain": props.get("gain", 0.5),
        "frequency": props.get("frequency", 1.0),
        "offset": props.get("offset", 0.0),
        "amplitude": props.get("amplitude", 1.0),
        "seed": props.get("seed", 0),
        "worley_feature": props.get("worley_feature", "f1"),
    }
    flag = validate("noise", "remap", props.get("remap", remap))   # Φ ∈ [-1, 1] or (Φ+1)/2
    return SolidNoise(**values), flag


def traverse_noise(noise, callback) -> None:
    """The traversed parameters of a noise plugin (shared by ``noise_volume``)."""
    for name in _PARAMS:
        callback.put(name, noise.params[name], mi.ParamFlags.Differentiable)
    callback.put("seed", noise.seed, mi.ParamFlags.NonDifferentiable)


def register() -> None:
    mi.register_texture("noise", lambda props: NoiseTexture(props))
