"""``mi-hypertex bake``: a scene's hypertexture medium baked into Mitsuba ``.vol`` grids
(with the ``heterogeneous`` XML that reads them) or one OpenVDB file
(:mod:`mi_hypertex.export`)."""

from __future__ import annotations

import time

from ._args import PROG, CLIError, add_define, positive


def add_parser(sub, common) -> None:
    p = sub.add_parser(
        "bake", parents=[common], help="bake a medium into .vol grids or an OpenVDB file",
        description="Sample a field medium of SCENE (σt, albedo, and the emission or "
                    "temperature where it has one) on a voxel grid over its proved bounds "
                    "and write OUT.vol (+ OUT_albedo.vol, OUT_radiance.vol and "
                    "OUT_medium.xml, a heterogeneous medium reading them) or OUT.vdb "
                    "(grids density, color, emission, flame, temperature; the vdb extra).")
    p.add_argument("scene", metavar="SCENE", help="scene file, or a bundled scene by name")
    p.add_argument("-o", "--output", required=True, metavar="OUT.vol|OUT.vdb")
    p.add_argument("--res", type=positive, default=64, metavar="N",
                   help="voxels along the longest axis of the bounds (cubic voxels; "
                        "default 64)")
    p.add_argument("--medium", metavar="ID",
                   help="the medium's id (needed when the scene has several)")
    p.add_argument("--time", type=float, metavar="T",
                   help="set every 'time' parameter (deformations) to T seconds first")
    add_define(p)
    p.set_defaults(func=run)


def field_media(scene) -> list:
    """The field media (``hypertexture``, ``hypertexture_blend``) inside the scene's
    shapes, each once."""
    found, seen = [], set()
    for shape in scene.shapes():
        for medium in (shape.interior_medium(), shape.exterior_medium()):
            if medium is not None and hasattr(medium, "field") and id(medium) not in seen:
                seen.add(id(medium))
                found.append(medium)
    return found


def pick_medium(scene, medium_id: str | None, what: str):
    media = field_media(scene)
    if not media:
        raise CLIError(f"{what} has no hypertexture medium to bake")
    if medium_id is not None:
        chosen = [m for m in media if m.id() == medium_id]
        if not chosen:
            raise CLIError(f"{what} has no hypertexture medium with id '{medium_id}' "
                           f"(ids: {', '.join(repr(m.id()) for m in media)})")
        return chosen[0]
    if len(media) > 1:
        raise CLIError(f"{what} has {len(media)} hypertexture media: choose one with "
                       f"--medium ({', '.join(repr(m.id()) for m in media)})")
    return media[0]


def set_time(scene, t: float, what: str) -> list[str]:
    """Set every traversed ``time`` parameter to ``t``; returns the keys."""
    import mitsuba as mi
    params = mi.traverse(scene)
    keys = [k for k in params.keys() if k == "time" or k.endswith(".time")]
    if not keys:
        raise CLIError(f"--time: {what} has no 'time' parameter (no deformation)")
    for k in keys:
        params[k] = t
    params.update()
    return keys


def run(args) -> int:
    from ..export import FORMATS, export_volume
    from ..scene import load_file
    from pathlib import Path

    if Path(args.output).suffix.lower() not in FORMATS:
        raise CLIError(f"output '{args.output}' must end in .vol or .vdb")
    if args.res < 2:
        raise CLIError("--res must be at least 2")
    t0 = time.perf_counter()
    scene = load_file(args.scene, dict(args.define))
    what = f"scene '{args.scene}'"
    if args.time is not None:
        set_time(scene, args.time, what)
    medium = pick_medium(scene, args.medium, what)
    files = export_volume(medium, args.output, args.res)
    print(f"{PROG}: wrote {', '.join(map(str, files))} in {time.perf_counter() - t0:.2f} s")
    return 0
