"""Spatially varying inputs of the field media (albedo, emission): a Mitsuba texture
(``rgb``, ``noise``, ``bitmap``…, evaluated at the point) or a Mitsuba volume
(``gridvolume`` — e.g. a baked or simulated grid —, ``noise_volume``, ``constvolume``),
and the check that finds textures Mitsuba silently turned into constant volumes."""

from __future__ import annotations

import mitsuba as mi

#: Inputs of Mitsuba's ``heterogeneous`` medium that must be volumes.
_VOLUME_INPUTS = ("sigma_t", "albedo", "radiance")


def texture_or_volume(props, name: str, default=None, emissive: bool = False):
    """The texture or volume given as ``name`` (a Volume as is; anything else through
    ``props.get_texture``/``get_emissive_texture``, which turns a number or an rgb into
    a texture).  Both kinds have ``eval(interaction, active)``; a SurfaceInteraction3f
    at the point serves both."""
    if name in props:
        value = props.get(name)
        if isinstance(value, mi.Volume):
            return value
    if emissive:
        return props.get_emissive_texture(name)
    return props.get_texture(name) if default is None else props.get_texture(name, default)


def constant_volume_traps(obj) -> list[str]:
    """Where, under ``obj`` (a scene or any Mitsuba object), a spatially varying texture
    was given to ``heterogeneous`` as a volume: Mitsuba wraps it into a ``constvolume``
    that evaluates it once, a constant.  Returns one readable line per case."""
    found: list[str] = []
    seen: set[int] = set()

    def walk(o, path):
        for name, child in _children(o):
            if id(child) in seen:
                continue
            seen.add(id(child))
            where = f"{path}.{name}" if path else name
            if child.class_name() == "HeterogeneousMedium":
                for vname, vol in _children(child):
                    if vname in _VOLUME_INPUTS and vol.class_name() == "ConstVolume":
                        for _, tex in _children(vol):
                            varying = getattr(tex, "is_spatially_varying", lambda: False)
                            if isinstance(tex, mi.Texture) and varying():
                                found.append(
                                    f"heterogeneous '{child.id() or where}': '{vname}' is a "
                                    f"texture ({_kind(tex)}), which Mitsuba evaluates as a "
                                    "constant volume; give a volume instead (e.g. "
                                    "<volume type=\"noise_volume\"> for noise, or a "
                                    "gridvolume)")
            walk(child, where)

    walk(obj, "")
    return found


def _kind(tex) -> str:
    return {"NoiseTexture": "noise"}.get(type(tex).__name__, tex.class_name())


class _Children(mi.TraversalCallback):
    def __init__(self):
        super().__init__()
        self.items = []

    def put(self, name, value, *rest):
        if isinstance(value, mi.Object):
            self.items.append((name, value))

    def put_object(self, name, value, *rest):
        if isinstance(value, mi.Object):
            self.items.append((name, value))

    def put_value(self, *args):
        pass


def _children(obj):
    cb = _Children()
    obj.traverse(cb)
    return cb.items
