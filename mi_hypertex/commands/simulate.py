"""``mi-hypertex simulate`` and ``mi-hypertex preview``: the particle motion of a scene's
``particle_deformation`` alone, without rendering (the paper's interactive motion design
step, §3 and Fig. 9).

    mi-hypertex simulate scenes/pawn_waving.xml --frames 48 -o out/pawn.npz
    mi-hypertex preview scenes/pawn_waving.xml --frames 48 -o out/pawn_preview

``simulate`` writes an .npz with ``rest`` (N×3), ``positions`` (frames×N×3), ``stiffness``
(N), ``times`` (frames), ``fps``, ``grid_count`` (the first particles are the grid inside
the support, the others H's vertices) and, for a mesh boundary, ``faces`` (H's triangles
as indices of particles).  ``preview`` writes one PNG per frame: the particles coloured
by stiffness and the deformed mesh Ω(H) (matplotlib, imported only here).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path


def add_parser(sub, common) -> None:
    from ._args import add_define, positive

    def shared(p):
        p.add_argument("scene", metavar="SCENE.xml")
        p.add_argument("--frames", type=positive, default=24,
                       help="number of frames (default 24)")
        p.add_argument("--fps", type=float, help="frames per second (default: the "
                       "deformation's own fps)")
        p.add_argument("--start", type=float, default=0.0,
                       help="time of the first frame in seconds (default 0)")
        add_define(p)

    p = sub.add_parser("simulate", parents=[common], help="run a scene's particle "
                       "dynamics alone and save the positions (.npz)",
                       description="Simulate the particle_deformation of SCENE.xml and "
                       "write rest, positions, stiffness and times to OUT.npz.")
    shared(p)
    p.add_argument("-o", "--output", metavar="OUT.npz",
                   help="output file (default: out/<scene name>_particles.npz)")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("preview", parents=[common], help="quick PNG frames of the "
                       "particles and of the deformed mesh",
                       description="Draw the particles of SCENE.xml coloured by stiffness "
                       "and the deformed boundary mesh, one PNG per frame in DIR.")
    shared(p)
    p.add_argument("-o", "--output", metavar="DIR",
                   help="output folder (default: out/<scene name>_preview)")
    p.add_argument("--size", type=positive, default=640, help="image width in pixels "
                   "(default 640)")
    p.set_defaults(func=_cmd_preview)


def deformations(scene) -> list:
    """The distinct ParticleDeformation models of a loaded scene (media inside shapes,
    and the fields of ``hypertexture_surface`` shapes)."""
    found = []
    for shape in scene.shapes():
        for medium in (shape.interior_medium(), getattr(shape, "field_medium", None)):
            model = getattr(getattr(medium, "field", None), "deformation", None)
            if model is not None and all(model is not m for m in found):
                found.append(model)
    return found


def run_frames(scene_path, frames: int, fps=None, start: float = 0.0, defaults=None):
    """(model, times, positions (frames, N, 3) float32) for the scene's deformation."""
    import numpy as np

    from ._args import CLIError
    from ..scene import load_file

    scene = load_file(scene_path, dict(defaults or {}))
    models = deformations(scene)
    if not models:
        raise CLIError(f"scene '{scene_path}' has no particle_deformation (a <texture "
                       "type=\"particle_deformation\" name=\"deformation\"> inside a "
                       "hypertexture medium)")
    if len(models) > 1:
        print(f"mi-hypertex: note: {len(models)} deformations in the scene; using the "
              "first", file=sys.stderr)
    model = models[0]
    if fps is not None:
        model.set_fps(fps)
    if start < 0:
        raise CLIError(f"--start must be >= 0, got {start}")
    times = start + np.arange(frames) / model.fps
    positions = np.empty((frames, model.count, 3), np.float32)
    for k, t in enumerate(times):
        model.set_time(float(t), lookup=False)
        positions[k] = model.positions()
    return model, times, positions


def _cmd_simulate(args) -> int:
    import numpy as np

    from ._args import CLIError
    out = Path(args.output or os.path.join("out", Path(args.scene).stem + "_particles.npz"))
    if out.suffix.lower() != ".npz":
        raise CLIError(f"output '{out}' must end in .npz")
    from ..atomic import atomic_output, check_output_path
    check_output_path(out, make_parents=True)
    t0 = time.perf_counter()
    model, times, positions = run_frames(args.scene, args.frames, args.fps, args.start,
                                         dict(args.define))
    seconds = time.perf_counter() - t0
    extra = {"faces": model.faces} if model.faces is not None else {}
    with atomic_output(out) as tmp:
        np.savez_compressed(tmp, rest=model.rest.astype(np.float32), positions=positions,
                            stiffness=model.stiffness_array(), times=times, fps=model.fps,
                            grid_count=model.grid_count, **extra)
    print(f"mi-hypertex: wrote {out} ({model.count} particles, {len(times)} frames at "
          f"{model.fps:g} fps, {model.frame_substeps} sub-step(s) per frame, scheme "
          f"{model.scheme}) in {seconds:.2f} s")
    return 0


def _cmd_preview(args) -> int:
    out = Path(args.output or os.path.join("out", Path(args.scene).stem + "_preview"))
    t0 = time.perf_counter()
    model, times, positions = run_frames(args.scene, args.frames, args.fps, args.start,
                                         dict(args.define))
    t_sim = time.perf_counter() - t0
    from ..deform.preview import draw_frames
    paths = draw_frames(out, model, times, positions, width=args.size)
    seconds = time.perf_counter() - t0
    print(f"mi-hypertex: wrote {len(paths)} frames to {out}/ ({model.count} particles; "
          f"simulation {t_sim:.2f} s, {(seconds - t_sim) / max(len(paths), 1):.2f} s per "
          "drawn frame)")
    return 0
