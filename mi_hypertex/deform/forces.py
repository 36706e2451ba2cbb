r"""External forces on the particles (paper §3): gravity, a constant force, wind and the
outward push of the ``burning`` mode, as one acceleration field a(x, t).

Wind is "a 3D force field based on a low frequency noise which can be assimilated to
wind" (§3): three decorrelated Perlin fBm channels Nₖ ∈ [−1, 1] (seeds s, s+1, s+2)

    wind(x, t) = wind_strength · (wind_direction + N(wind_frequency·x + wind_rate·t·ê)),

ê a fixed unit vector off every axis, so the gusts change in time at ``wind_rate`` noise
cells per second while ``wind_direction`` sets the mean wind (its length relative to the
gusts, whose channels are each at most 1).
"""

from __future__ import annotations

import mitsuba as mi

from ..noise import SolidNoise

#: Direction along which the wind's noise pattern drifts in noise space (unit, skew).
DRIFT = (0.5773503, 0.4082483, 0.7071068)

#: fBm octaves of each wind channel (low-frequency: few octaves).
WIND_OCTAVES = 2


class Forces:
    """a(x, t) = gravity + (force + wind(x, t) + burn·n̂ᵢ)/mass, per particle.

    ``params``: a dict of opaque Dr.Jit values (mass, gravity, force, wind_strength,
    wind_frequency, wind_rate, wind_direction, burn_strength) read at trace time, so
    new values never recompile.  ``wind``: whether wind code is traced.  ``outward``:
    per-particle unit directions away from the skeleton (mi.Vector3d) for the burning
    push, or None."""

    def __init__(self, params: dict, wind: bool, seed: int, outward=None):
        self.params = params
        self.outward = outward
        self.channels = ([SolidNoise(basis="perlin", fractal="fbm", octaves=WIND_OCTAVES,
                                     frequency=1.0, seed=(seed + k) % 2 ** 32)
                          for k in range(3)] if wind else None)

    def __call__(self, x, t):
        prm = self.params
        inv_mass = 1.0 / mi.Float64(prm["mass"])
        force = mi.Vector3d(prm["force"])
        if self.channels is not None:
            force += mi.Float64(prm["wind_strength"]) * self.wind_direction(x, t)
        if self.outward is not None:
            force += mi.Float64(prm["burn_strength"]) * self.outward
        return mi.Vector3d(prm["gravity"]) + force * inv_mass

    def wind_direction(self, x, t):
        """wind_direction + N(q): the wind per unit strength at x (mi.Point3d), t."""
        prm = self.params
        drift = mi.Vector3f(*DRIFT) * (mi.Float(prm["wind_rate"]) * mi.Float(t))
        q = mi.Point3f(x) * mi.Float(prm["wind_frequency"]) + drift
        gust = mi.Vector3d(*(mi.Float64(c.eval(q)) for c in self.channels))
        return mi.Vector3d(prm["wind_direction"]) + gust
