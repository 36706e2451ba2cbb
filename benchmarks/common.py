"""Shared helpers of the benchmarks: the machine they ran on, timers that respect Dr.Jit's
asynchronous launches, process memory, error metrics and the RESULTS.md sections.

Timing rules (DESIGN.md, "Tests and benchmarks"): LLVM kernels launch asynchronously, so
every timer stops after ``dr.sync_thread()``; the first run of a kernel pays tracing and
compilation, so a warm-up run comes first and its extra cost is reported separately as
"compile" (with the code-generation time Dr.Jit itself records in its kernel history).
Timings on shared machines are noisy: compare ratios measured in the same run.
"""

from __future__ import annotations

import os
import platform
import re
import resource
import subprocess
import sys
import time
from contextlib import contextmanager

import drjit as dr
import mitsuba as mi
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
RESULTS = os.path.join(HERE, "RESULTS.md")


# -- machine ---------------------------------------------------------------------------
def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_info() -> dict:
    """What the numbers were measured on."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count()
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                                capture_output=True, text=True, timeout=10).stdout.strip()
    except Exception:
        commit = "?"
    try:
        mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 ** 30
    except (ValueError, OSError):
        mem = float("nan")
    return {
        "cpu": cpu_model(),
        "cores": cores,
        "memory_gib": round(mem, 1),
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "variant": mi.variant(),
        "llvm": ".".join(map(str, dr.detail.llvm_version())),
        "mitsuba": mi.__version__,
        "drjit": dr.__version__,
        "numpy": np.__version__,
        "commit": commit or "?",
        "date": time.strftime("%Y-%m-%d %H:%M %Z"),
    }


def machine_markdown(info: dict) -> str:
    return (f"Machine: {info['cpu']}, {info['cores']} cores, {info['memory_gib']} GiB, "
            f"{info['os']}; Python {info['python']}, Mitsuba {info['mitsuba']}, "
            f"Dr.Jit {info['drjit']}, LLVM {info['llvm']}, variant `{info['variant']}`; "
            f"commit {info['commit']}, {info['date']}.")


# -- timing ----------------------------------------------------------------------------
def sync():
    dr.sync_thread()


@contextmanager
def stopwatch(out: dict, key: str = "seconds"):
    """``with stopwatch(d): ...`` stores the wall time in ``d[key]``, after every
    pending Dr.Jit launch has finished."""
    sync()
    t0 = time.perf_counter()
    try:
        yield out
    finally:
        sync()
        out[key] = time.perf_counter() - t0


def extract_tree(rev: str, folder: str) -> str:
    """The tree of git revision ``rev`` of this repository written into ``folder`` (the
    *before* side of a same-run A/B: ``git archive`` | ``tar``); ``folder``."""
    os.makedirs(folder, exist_ok=True)
    archive = subprocess.run(["git", "archive", rev], cwd=ROOT, capture_output=True,
                             check=True).stdout
    subprocess.run(["tar", "-x", "-C", folder], input=archive, check=True)
    return folder


def counting_medium(name: str = "bench_counting"):
    """Registers (once per name) and returns the plugin name of a medium that forwards
    to its nested ``inner`` medium and counts in ``.counter``, with one atomic add per
    call and lane, the points ``get_scattering_coefficients`` is evaluated at (the
    medium samples of a render; for counting renders only, the timed ones use the bare
    media)."""
    if name in _COUNTING:
        return name

    class Counting(mi.Medium):
        def __init__(self, props):
            mi.Medium.__init__(self, props)
            self.inner = props.get("inner")
            self.m_is_homogeneous = False
            self.m_has_spectral_extinction = False
            self.counter = dr.zeros(mi.UInt32, 1)

        def get_majorant(self, mei, active=True):
            return self.inner.get_majorant(mei, active)

        def intersect_aabb(self, ray):
            return self.inner.intersect_aabb(ray)

        def get_scattering_coefficients(self, mei, active=True):
            dr.scatter_reduce(dr.ReduceOp.Add, self.counter, mi.UInt32(1), mi.UInt32(0),
                              active, mode=dr.ReduceMode.Local)
            return self.inner.get_scattering_coefficients(mei, active)

        def traverse(self, cb):
            pass

    mi.register_medium(name, lambda props: Counting(props))
    _COUNTING.add(name)
    return name


_COUNTING: set = set()


def timed(fn, *args, **kw):
    """(result, seconds) of ``fn(*args, **kw)``, its Dr.Jit outputs evaluated."""
    sync()
    t0 = time.perf_counter()
    result = fn(*args, **kw)
    dr.eval(result)
    sync()
    return result, time.perf_counter() - t0


class KernelLog:
    """Collects Dr.Jit's kernel history (``dr.JitFlag.KernelHistory``) for a block:
    kernel count, compiled vs cache hits, code-generation (compile) time, launches'
    execution time and the largest kernel's size."""

    def __enter__(self):
        self._was = dr.flag(dr.JitFlag.KernelHistory)
        dr.kernel_history()                       # clear
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        return self

    def __exit__(self, *exc):
        sync()
        self.kernels = [k for k in dr.kernel_history()
                        if k.get("type") == dr.KernelType.JIT]
        dr.set_flag(dr.JitFlag.KernelHistory, self._was)
        return False

    def _seconds(self, key: str) -> float:   # ms in the history
        return sum(k.get(key, 0.0) for k in self.kernels) / 1000.0

    @property
    def codegen_s(self) -> float:
        """Compile time: Dr.Jit's code generation and the backend's (LLVM / NVRTC)."""
        return self.frontend_s + self.backend_s

    @property
    def frontend_s(self) -> float:
        return self._seconds("codegen_time")

    @property
    def backend_s(self) -> float:
        return self._seconds("backend_time")

    @property
    def hits(self) -> int:
        return len(self.kernels) - self.compiled

    @property
    def execution_s(self) -> float:
        return self._seconds("execution_time")

    @property
    def compiled(self) -> int:
        return sum(1 for k in self.kernels if not k.get("cache_hit", False))

    def largest(self) -> dict:
        return max(self.kernels, key=lambda k: k.get("operation_count", 0), default={})


def render(scene, spp: int, seed: int = 0) -> np.ndarray:
    img = mi.render(scene, spp=spp, seed=seed)
    dr.eval(img)
    sync()
    return np.array(img, dtype=np.float64)[..., :3]


def warm_and_time(scene, spp: int, seeds=(1,), warm_seed: int = 10_000):
    """Render once to compile (``compile_s`` = that run's time minus the median timed
    run, ``codegen_s`` = Dr.Jit's own compile time), then once per seed, timed.
    Returns (images, seconds per run, info dict)."""
    info = {}
    with KernelLog() as log, stopwatch(info, "warm_s"):
        render(scene, spp, warm_seed)
    images, seconds = [], []
    for s in seeds:
        d = {}
        with stopwatch(d):
            images.append(render(scene, spp, s))
        seconds.append(d["seconds"])
    info["codegen_s"] = log.codegen_s
    info["compiled_kernels"] = log.compiled
    info["compile_s"] = max(info["warm_s"] - float(np.median(seconds)), 0.0)
    return images, seconds, info


# -- memory ----------------------------------------------------------------------------
def _status_kib(field: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(re.findall(r"\d+", line)[0])
    except OSError:
        pass
    return None


def rss_mib() -> float:
    """Current resident set size of this process."""
    kib = _status_kib("VmRSS")
    return kib / 1024 if kib is not None else float("nan")


def peak_rss_mib() -> float:
    """Peak resident set size since start (or since :func:`reset_peak_rss`)."""
    kib = _status_kib("VmHWM")
    if kib is None:
        kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kib / 1024


def reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS counter (Linux: write 5 to /proc/self/clear_refs);
    False where that is not allowed, then peaks only grow over the whole run."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


# -- errors ----------------------------------------------------------------------------
def prism_points(skin, h_top, n, rng, faces=None):
    """``n`` points inside a texel skin's prisms, uniform in (face, barycentric, height
    in [0, h_top]): the face drawn by area, or (``faces`` = K) uniformly among the first
    K faces."""
    a, e1, e2, na, d1, d2 = skin._face_np
    if faces is None:
        area = np.linalg.norm(np.cross(e1, e2), axis=1)
        k = rng.choice(len(a), size=n, p=area / area.sum())
    else:
        k = rng.integers(0, faces, n)
    u, v = rng.uniform(size=(2, n))
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    h = rng.uniform(0, h_top, n)
    g = a[k] + u[:, None] * e1[k] + v[:, None] * e2[k]
    return g + h[:, None] * (na[k] + u[:, None] * d1[k] + v[:, None] * d2[k])


def rmse(img: np.ndarray, ref: np.ndarray) -> float:
    return float(np.sqrt(np.mean((np.asarray(img) - np.asarray(ref)) ** 2)))


# -- RESULTS.md ------------------------------------------------------------------------
def write_section(name: str, body: str, path: str = RESULTS) -> None:
    """Replace (or append) the block between ``<!-- name:begin -->`` and
    ``<!-- name:end -->`` in RESULTS.md, leaving other benchmarks' sections alone."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    block = f"{begin}\n{body.rstrip()}\n{end}\n"
    text = open(path).read() if os.path.exists(path) else \
        "# Benchmark results\n\nEach section is generated by the script it names; " \
        "rerun that script to update it.\n\n"
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        tail = rest.split(end, 1)[1].lstrip("\n")
        text = head + block + ("\n" + tail if tail else "")
    else:
        text = text.rstrip("\n") + "\n\n" + block
    with open(path, "w") as f:
        f.write(text)


def markdown_table(header: list[str], rows: list[list]) -> str:
    def cell(x):
        if isinstance(x, float):
            if x != x:
                return "–"
            return f"{x:.3g}" if abs(x) < 1e4 else f"{x:.3e}"
        return str(x)
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(x) for x in r) + " |" for r in rows]
    return "\n".join(lines)


def command_line() -> str:
    args = " ".join(sys.argv[1:])
    script = os.path.relpath(os.path.abspath(sys.argv[0]), ROOT)
    return f"python {script} {args}".rstrip()
