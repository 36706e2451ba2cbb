"""Build hook: the repository's ``scenes/`` (XML scenes, timelines, meshes) is copied
into the package as ``mi_hypertex/scenes/`` so the wheel can render them from anywhere
(``mi_hypertex.resources``).  Everything else is in pyproject.toml."""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

SCENE_FILES = ("*.xml", "*.json", "*.toml", "meshes/*.ply", "meshes/*.obj")


class BuildWithScenes(build_py):
    def run(self):
        super().run()
        src = Path(__file__).resolve().parent / "scenes"
        dst = Path(self.build_lib) / "mi_hypertex" / "scenes"
        for pattern in SCENE_FILES:
            for f in src.glob(pattern):
                target = dst / f.relative_to(src)
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(f, target)


setup(cmdclass={"build_py": BuildWithScenes})
