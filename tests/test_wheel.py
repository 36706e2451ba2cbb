"""The wheel works alone: built from a clean copy of the tree, installed into a fresh
virtual environment (no source tree on the path; dependencies from pip's cache), it
renders a bundled scene by name and runs a fit from another directory.

About 30-60 s on the shared 2-core machine (most of it pip installing Mitsuba from the
cache): marked ``wheel`` so it can be selected or skipped by hand; CI runs it.
"""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.wheel


def _run(cmd, cwd, env, timeout=600):
    p = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True,
                       text=True, timeout=timeout)
    assert p.returncode == 0, f"{cmd}\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}"
    return p.stdout


def _clean_copy(dst: Path) -> Path:
    """The tracked and the new (not ignored) files of the work tree: no build/, no
    stale egg-info, no virtual environment."""
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard",
                            "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for rel in filter(None, files.decode().split("\0")):
        src = ROOT / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)
    return dst


@pytest.fixture(scope="module")
def wheel_env(tmp_path_factory):
    if shutil.which("git") is None:
        pytest.skip("git is needed to copy the tracked files")
    base = tmp_path_factory.mktemp("wheel")
    src = _clean_copy(base / "src")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    _run([sys.executable, "-m", "pip", "wheel", "--no-build-isolation", "--no-deps", "-q",
          "-w", base / "dist", src], base, env)
    wheel = next((base / "dist").glob("mi_hypertex-*.whl"))
    venv = base / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], base, env)
    python = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", python, "install", "-q", wheel], base, env)
    env["MI_HYPERTEX_VARIANT"] = "llvm_ad_rgb"
    elsewhere = base / "elsewhere"
    elsewhere.mkdir()
    return {"wheel": wheel, "bin": venv / "bin", "python": python, "env": env,
            "cwd": elsewhere}


def test_wheel_contents(wheel_env):
    with zipfile.ZipFile(wheel_env["wheel"]) as z:
        names = set(z.namelist())
        meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
        metadata = z.read(meta).decode()
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    assert "License-Expression: BSD-3-Clause" in metadata
    assert "OpenEXR" not in metadata.split("Provides-Extra")[0]     # not a dependency
    for f in ("mi_hypertex/scenes/fur_ball.xml", "mi_hypertex/scenes/meshes/teapot.ply",
              "mi_hypertex/scenes/fit_closeup.xml"):
        assert f in names
    assert not any("/tests/" in n or n.startswith("tests/") for n in names)


def test_wheel_renders_and_fits_from_another_directory(wheel_env):
    env, cwd, bin_ = wheel_env["env"], wheel_env["cwd"], wheel_env["bin"]
    where = _run([wheel_env["python"], "-c", "import mi_hypertex; print(mi_hypertex.__file__)"],
                 cwd, env)
    assert str(ROOT) not in where and "site-packages" in where     # the installed copy
    cli = bin_ / "mi-hypertex"
    _run([cli, "render", "fur_ball", "-o", "fur.exr", "--res", "16x12", "--spp", "2", "-q"],
         cwd, env)
    assert (cwd / "fur.exr").exists() and (cwd / "fur.png").exists()
    # an optional import names its extra (the base install has no scikit-image)
    p = subprocess.run([str(cli), "render", "fit_closeup", "-o", "x.exr", "-q"], cwd=cwd,
                       env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 2 and "pip install 'mi-hypertex[surface]'" in p.stderr, p.stderr
    # a fit: the target rendered at alpha 0.7, the fit started from the scene's 0.9
    small = ["-D", "resx=12", "-D", "resy=12"]
    _run([cli, "render", "fur_ball", "-o", "target.exr", *small, "-D", "alpha=0.7",
          "--spp", "4", "-q"], cwd, env)
    out = _run([cli, "fit", "fur_ball", "--target", "target.exr", "--params", "alpha",
                "--iterations", "2", "--spp", "2", *small, "-o", "fitted.xml", "-q",
                "--optimizer", "adam", "--integrator", "prbvolpath"], cwd, env)
    assert "alpha" in out and (cwd / "fitted.xml").exists()
    fitted = (cwd / "fitted.xml").read_text()
    assert '<default name="alpha" value="0.9"/>' not in fitted
    assert '<default name="resx" value="12"/>' in fitted    # the -D values written in
