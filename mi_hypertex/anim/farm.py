"""Frames as Ray tasks, on this machine or on a cluster (``--ray auto|ADDRESS``).

Each task renders one frame.  A worker process keeps the scene it loaded (keyed by the
job), so it compiles the kernels once and reuses them for every later frame it gets.
In every worker the task itself selects the Mitsuba variant and imports ``mi_hypertex``
(Mitsuba's Python plugins are registered per process and per variant: a worker that
only unpickled a function would know none of them).

Results come back in frame order.  A frame whose task raised (or whose worker died) is
submitted again, up to ``retries`` more times, and each failure is reported through
``log`` and kept in the frame's stats entry (``attempts``, ``errors``); frames that
still fail are listed in a :class:`FarmError` after all the others are done.

``'auto'`` connects to a running cluster (``ray start --head``) or, when there is none,
starts a local one with one CPU per worker.  With a cluster the scene's folder travels
as the job's ``working_dir`` and ``mi_hypertex`` as a ``py_module`` (Ray uploads both),
so the scene and its meshes must sit in or below that folder.
"""

from __future__ import annotations

import os
import socket

PROG = "mi-hypertex animate"

#: Worker-side cache: job key → FrameRenderer (one per worker process).
_RENDERERS: dict = {}


class FarmError(RuntimeError):
    """Frames that failed on every attempt."""


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def render_task(job, frame: int, attempt: int, cpus: int):
    """Body of one Ray task: (frame, image, stats entry).  ``attempt`` counts from 0."""
    import mi_hypertex
    import mitsuba as mi
    if job.variant and mi.variant() != job.variant:
        mi_hypertex.set_variant(job.variant)
    if str(mi.variant()).startswith("llvm"):
        import drjit as dr
        if dr.thread_count() != cpus:
            dr.set_thread_count(cpus)           # one worker per CPU it was given
    from .renderer import FrameRenderer
    key = job.key()
    renderer = _RENDERERS.get(key)
    if renderer is None:
        _RENDERERS.clear()                      # one scene per worker at a time
        renderer = _RENDERERS[key] = FrameRenderer(job)
    image, entry = renderer.render(frame)
    entry["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return frame, image, entry


def ray_frames(job, frames, address: str = "auto", workers: int | None = None,
               retries: int = 2, log=print, cpus_per_worker: int = 1, task=None):
    """Yield ``(frame, image, entry)`` for ``frames``, in order, rendered by Ray.
    ``task``: the task body, ``(job, frame, attempt, cpus) -> (frame, image, entry)``
    (default :func:`render_task`; a wrapper of it, e.g. one that watches or fails)."""
    import mitsuba as mi
    import ray

    if job.variant is None:
        from dataclasses import replace
        job = replace(job, variant=mi.variant())
    started, job = _connect(ray, address, job, workers, cpus_per_worker, log)
    try:
        total = int(ray.cluster_resources().get("CPU", 1))
        workers = workers or max(1, total // cpus_per_worker)
        remote = ray.remote(num_cpus=cpus_per_worker, max_retries=0)(task or render_task)
        log(f"{PROG}: Ray with {workers} worker(s) of {cpus_per_worker} CPU "
            f"({total} CPU in the cluster)")
        pending, queue = {}, list(frames)
        attempts = {f: 0 for f in frames}
        errors = {f: [] for f in frames}
        done, failed = {}, []
        order = list(frames)
        nxt = 0

        def submit(frame):
            ref = remote.remote(job, frame, attempts[frame], cpus_per_worker)
            pending[ref] = frame

        while queue and len(pending) < workers:
            submit(queue.pop(0))
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            ref = ready[0]
            frame = pending.pop(ref)
            attempts[frame] += 1
            try:
                _, image, entry = ray.get(ref)
            except (ray.exceptions.RayError, Exception) as e:  # task raised / worker died
                message = _first_line(e)
                errors[frame].append(message)
                if attempts[frame] <= retries:
                    log(f"{PROG}: frame {frame} failed (attempt {attempts[frame]}): "
                        f"{message}; retrying")
                    submit(frame)
                else:
                    log(f"{PROG}: frame {frame} failed {attempts[frame]} times: {message}")
                    failed.append(frame)
                    done[frame] = None
            else:
                entry["attempts"] = attempts[frame]
                if errors[frame]:
                    entry["errors"] = errors[frame]
                done[frame] = (image, entry)
            if queue and len(pending) < workers:
                submit(queue.pop(0))
            while nxt < len(order) and order[nxt] in done:      # in frame order
                item = done.pop(order[nxt])
                if item is not None:
                    yield order[nxt], item[0], item[1]
                nxt += 1
        if failed:
            raise FarmError(f"{PROG}: frame(s) {sorted(failed)} failed after "
                            f"{retries + 1} attempts: {errors[failed[0]][-1]}")
    finally:
        if started:
            ray.shutdown()


def _connect(ray, address, job, workers, cpus_per_worker, log):
    """ray.init for ``address``; returns (whether we started Ray here, the job as the
    workers must see it)."""
    from dataclasses import replace

    if ray.is_initialized():
        return False, replace(job, scene=os.path.abspath(job.scene))
    pkg = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    quiet = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
    if address == "auto":
        try:
            ray.init(address="auto", **_cluster_env(job, pkg), **quiet)
            return True, replace(job, scene=os.path.basename(job.scene))
        except (ConnectionError, RuntimeError):
            pass
        cpus = (workers or max(1, (os.cpu_count() or 1) // cpus_per_worker)) * cpus_per_worker
        path = os.pathsep.join(p for p in (pkg, os.environ.get("PYTHONPATH", "")) if p)
        ray.init(num_cpus=cpus, runtime_env={"env_vars": {"PYTHONPATH": path}}, **quiet)
        log(f"{PROG}: no Ray cluster found; started a local one with {cpus} CPU")
        return True, replace(job, scene=os.path.abspath(job.scene))
    ray.init(address=address, **_cluster_env(job, pkg), **quiet)
    return True, replace(job, scene=os.path.basename(job.scene))


def _cluster_env(job, pkg):
    scene_dir = os.path.dirname(os.path.abspath(job.scene))
    return {"runtime_env": {"working_dir": scene_dir,
                            "py_modules": [os.path.join(pkg, "mi_hypertex")]}}


def _first_line(e) -> str:
    cause = getattr(e, "cause", None)
    text = str(cause if cause is not None else e).strip()
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return lines[-1].strip() if lines else type(e).__name__
