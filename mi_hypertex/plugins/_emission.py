"""Emission parameters of the field media (``emission``, ``emission_skeleton`` +
``emission_boundary``, ``temperature_skeleton`` + ``temperature_boundary``,
``emission_scale``): reading, validation and traversal; the maths is in
:mod:`mi_hypertex.field.emission`."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..field.emission import (blackbody, blackbody_upper_bound, prepare_blackbody,
                              temperature_ramp)
from ..field.profile import ramp
from ..validation import check_params, check_texture_values, read
from ._spatial import texture_or_volume

#: The exclusive ways of giving Le, each a tuple of parameters given together.
MODES = {"constant": ("emission",),
         "ramp": ("emission_skeleton", "emission_boundary"),
         "blackbody": ("temperature_skeleton", "temperature_boundary")}


class MediumEmission:
    """Le(P) of a field medium, or nothing (:attr:`mode` is None, no code traced)."""

    def __init__(self, props, owner: str):
        given = {mode: [k for k in keys if k in props] for mode, keys in MODES.items()}
        modes = [mode for mode, keys in given.items() if keys]
        if len(modes) > 1:
            names = " / ".join(" + ".join(f"'{k}'" for k in MODES[m]) for m in modes)
            raise ValueError(f"{owner}: give only one kind of emission, got {names}")
        self.mode = modes[0] if modes else None          # None, constant, ramp, blackbody
        if self.mode and len(given[self.mode]) != len(MODES[self.mode]):
            raise ValueError(f"{owner}: an emission ramp needs both "
                             f"{' and '.join(repr(k) for k in MODES[self.mode])}")
        if "emission_scale" in props and self.mode is None:
            raise ValueError(f"{owner}: 'emission_scale' given without an emission "
                             "('emission', 'emission_skeleton' + 'emission_boundary' or "
                             "'temperature_skeleton' + 'temperature_boundary')")
        scale = read(props, owner, "emission_scale", 1.0)
        self.owner = owner
        self.scale = dr.opaque(mi.Float, scale)                          # JIT variable
        self.textures = {}                                               # name -> Texture
        self.temperatures = {}                                           # name -> Float
        if self.mode in ("constant", "ramp"):
            for key in MODES[self.mode]:
                self.textures[key] = texture_or_volume(props, key, emissive=True)
                check_texture_values(owner, key, self.textures[key], owner)
        elif self.mode == "blackbody":
            prepare_blackbody()
            for key in MODES[self.mode]:
                value = read(props, owner, key, 0.0)
                self.temperatures[key] = dr.opaque(mi.Float, value)     # JIT variable

    @property
    def needs_w(self) -> bool:
        """Whether Le depends on W (the ramps): the field is evaluated once more."""
        return self.mode in ("ramp", "blackbody")

    def eval(self, mei, w, active):
        """Le at the interaction (``w`` is W there, or None when not :attr:`needs_w`)."""
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.p = mei.p
        si.wavelengths = mei.wavelengths
        if self.mode == "constant":
            le = self.textures["emission"].eval(si, active)
        elif self.mode == "ramp":
            le = ramp(w, self.textures["emission_boundary"].eval(si, active),
                      self.textures["emission_skeleton"].eval(si, active))
        else:
            t = temperature_ramp(w, self.temperatures["temperature_boundary"],
                                 self.temperatures["temperature_skeleton"])
            le = blackbody(t, mei.wavelengths)
        le = dr.maximum(mi.Spectrum(le), 0.0) * self.scale
        return mi.Spectrum(dr.select(active & dr.isfinite(le), le, 0.0))

    def upper_bound(self) -> float:
        """A proved bound of every channel of Le over the medium (top level: reads
        values): the textures' ``max()`` (a ramp is a convex combination of its two
        ends); for the blackbody ramp, whose temperatures lie between its two ends,
        :func:`~mi_hypertex.field.emission.blackbody_upper_bound` over that range.  0
        without emission."""
        if self.mode is None:
            return 0.0
        scale = float(self.scale[0])
        if self.mode in ("constant", "ramp"):
            return scale * max(float(t.max()) for t in self.textures.values())
        ends = [float(v[0]) for v in self.temperatures.values()]
        return scale * float(np.max(blackbody_upper_bound(min(ends), max(ends))))

    def traverse(self, cb):
        if self.mode is None:
            return
        flags = mi.ParamFlags.Differentiable
        cb.put("emission_scale", self.scale, flags)
        for key, tex in self.textures.items():
            cb.put(key, tex, flags)
        for key, value in self.temperatures.items():
            cb.put(key, value, flags)

    def changed(self):
        if self.mode is None:
            return
        dr.make_opaque(self.scale, *self.temperatures.values())
        check_params(self.owner, {"emission_scale": self.scale, **self.temperatures,
                                  **self.textures}, self.owner)

    def describe(self) -> str:
        if self.mode is None:
            return "none"
        if self.mode == "blackbody":
            return ("blackbody " + ", ".join(f"{k} = {float(v[0])} K"
                                             for k, v in self.temperatures.items())
                    + f", scale = {float(self.scale[0])}")
        return f"{self.mode}, scale = {float(self.scale[0])}"
