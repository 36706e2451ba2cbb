"""The ``noise_volume`` plugin: :class:`~mi_hypertex.noise.SolidNoise` as a Mitsuba
volume (``heterogeneous``'s ``sigma_t``/``albedo``/``radiance``, our media's albedo and
emission, anywhere a volume is expected)."""

from __future__ import annotations

import mitsuba as mi
import numpy as np

from .noise_texture import read_noise, traverse_noise


#: Half-width of the (world, axis-aligned) box the volume reports as its bounds.
EXTENT = 1e5


class NoiseVolume(mi.Volume):
    r"""
    .. _volume-noise_volume:

    Solid noise volume (:monosp:`noise_volume`)
    -------------------------------------------

    The ``noise`` texture as a volume: Mitsuba turns a *texture* given where a volume is
    expected (``heterogeneous``'s ``sigma_t``, ``albedo``, ``radiance``) into a constant
    volume, so ``noise`` there would be a constant density; ``noise_volume`` is the same
    noise, evaluated at each point of the medium.  (``mi_hypertex.load_file`` and
    ``load_dict`` report the constant-volume case as an error.)

    .. pluginparameters::

     * - basis, fractal, octaves, lacunarity, gain, frequency, offset, amplitude, seed,
         worley_feature
       - (as ``noise``)
       - As in the ``noise`` texture, with the same defaults, ranges and traversed
         (|exposed|, |differentiable|) parameters.
     * - remap
       - |bool|
       - Return (Φ + 1)/2 ∈ [0, 1] (default: **true**, unlike ``noise``: a density or an
         albedo must not be negative) or, when false, Φ ∈ [-1, 1].
     * - scale
       - |float|
       - Factor on the value, > 0 (default: 1): a ``sigma_t`` in [0, scale]. Not
         traversed (``heterogeneous`` has its own ``scale``).
     * - to_world
       - |transform|
       - Places the noise: the value at world point p is that of the noise at
         to_world⁻¹·p (default: identity, the world-space noise of the texture).
         The volume has no bounds of its own (it reports a box of half-width 1e5): the
         shape that holds the medium decides where it is.

    ``max()`` is the proven bound (min(1, |amplitude|), remapped, times ``scale``), which
    ``heterogeneous`` uses as its majorant: it never underestimates.

    .. tabs::

        .. code-tab:: xml

            <medium type="heterogeneous">
                <volume type="noise_volume" name="sigma_t">
                    <string name="fractal" value="turbulence"/>
                    <float name="frequency" value="3"/>
                </volume>
                <float name="scale" value="8"/>
            </medium>

        .. code-tab:: python

            'type': 'heterogeneous',
            'sigma_t': {'type': 'noise_volume', 'fractal': 'turbulence', 'frequency': 3},
            'scale': 8
    """

    #: Its parameters' rules in mi_hypertex.validation (those of ``noise``).
    VALIDATION_KIND = "noise"

    def __init__(self, props: mi.Properties):
        to_world = props.get("to_world", mi.ScalarTransform4f())
        # Mitsuba's media clip a volume to its bbox(), which the base class makes the
        # image of the unit cube under 'to_world': the noise has no bounds, so the base
        # gets a box of half-width EXTENT and the shape holding the medium bounds it.
        bounds = mi.Properties()
        bounds["to_world"] = mi.ScalarTransform4f().translate(-EXTENT) @ \
            mi.ScalarTransform4f().scale(2 * EXTENT)
        super().__init__(bounds)
        self.noise, self.remap = read_noise(props, remap=True)
        scale = props.get("scale", 1.0)
        if not isinstance(scale, (int, float)) or not (0 < float(scale) < float("inf")):
            raise ValueError(f"noise_volume: 'scale' must be a finite number > 0, got {scale!r}")
        self.scale = float(scale)
        inverse = np.array(to_world.inverse().matrix, np.float64).reshape(4, 4)
        self._identity = bool(np.allclose(inverse, np.eye(4)))
        self.to_local = mi.Transform4f(np.ascontiguousarray(inverse, np.float32))

    # ------------------------------------------------------------ evaluation

    def _value(self, it):
        p = it.p if self._identity else self.to_local @ it.p
        phi = self.noise.eval(p)
        v = 0.5 * phi + 0.5 if self.remap else phi
        return v * self.scale if self.scale != 1.0 else v

    def eval(self, it, active=True):
        return mi.UnpolarizedSpectrum(self._value(it))

    def eval_1(self, it, active=True):
        return self._value(it)

    def eval_3(self, it, active=True):
        return mi.Vector3f(self._value(it))

    def eval_6(self, it, active=True):
        v = self._value(it)
        return mi.ArrayXf([v] * 6)

    def max(self):
        bound = self.noise.value_bound()
        return (0.5 * bound + 0.5 if self.remap else bound) * self.scale

    def max_per_channel(self):
        return [self.max()] * 3

    # ------------------------------------------------------------ parameters

    def traverse(self, callback):
        traverse_noise(self.noise, callback)

    def parameters_changed(self, keys=[]):
        self.noise.refresh()

    def to_string(self):
        inner = repr(self.noise).replace("\n", "\n  ")
        return (f"NoiseVolume[\n  remap = {self.remap},\n  scale = {self.scale},\n"
                f"  noise = {inner}\n]")


def register() -> None:
    # Mitsuba has no register_volume: a texture factory that returns a Volume is looked
    # up by name and accepted wherever a volume is expected (XML <volume>, dicts).
    mi.register_texture("noise_volume", lambda props: NoiseVolume(props))
