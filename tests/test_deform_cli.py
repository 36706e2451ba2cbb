"""`mi-hypertex simulate` and `mi-hypertex preview`."""

import numpy as np
import pytest

from mi_hypertex.cli import main

SCENE = """\
<scene version="3.0.0">
  <default name="stiffness" value="20"/>
  <default name="wind_strength" value="2"/>
  <shape type="cube">
    <transform name="to_world"><scale value="2"/></transform>
    <bsdf type="null"/>
    <medium type="hypertexture" name="interior">
      <shape type="{boundary}" name="boundary"/>
      <string name="skeleton" value="point 0 0 0"/>
      <texture type="particle_deformation" name="deformation">
        <float name="spacing" value="0.4"/>
        <float name="stiffness" value="$stiffness"/>
        <float name="wind_strength" value="$wind_strength"/>
      </texture>
    </medium>
  </shape>
</scene>
"""


@pytest.fixture
def scene(tmp_path):
    path = tmp_path / "deformed.xml"
    path.write_text(SCENE.format(boundary="cube"))
    return path


def test_simulate_writes_the_particle_motion(scene, tmp_path, capsys):
    out = tmp_path / "p.npz"
    assert main(["simulate", str(scene), "--frames", "6", "--fps", "12", "-o", str(out)]) == 0
    d = np.load(out)
    n = len(d["rest"])
    assert d["positions"].shape == (6, n, 3) and d["stiffness"].shape == (n,)
    assert np.allclose(d["times"], np.arange(6) / 12) and float(d["fps"]) == 12
    assert np.allclose(d["positions"][0], d["rest"])              # frame 0 at rest
    moved = np.abs(d["positions"][-1] - d["rest"]).max()
    assert moved > 1e-3
    assert d["faces"].max() < n and d["faces"].min() >= int(d["grid_count"])
    # -D reaches the deformation: a stiffer spring moves less
    stiff = tmp_path / "s.npz"
    assert main(["simulate", str(scene), "--frames", "6", "--fps", "12", "-D",
                 "stiffness=2000", "-o", str(stiff)]) == 0
    assert np.abs(np.load(stiff)["positions"][-1] - d["rest"]).max() < 0.1 * moved
    assert np.allclose(np.load(stiff)["stiffness"], 2000)


def test_preview_writes_one_png_per_frame(scene, tmp_path):
    import imageio.v3 as iio
    out = tmp_path / "frames"
    assert main(["preview", str(scene), "--frames", "3", "--size", "320", "-o",
                 str(out)]) == 0
    frames = sorted(out.glob("frame_*.png"))
    assert len(frames) == 3
    img = iio.imread(frames[-1])
    assert img.shape[1] == 320 and img.std() > 0


def test_errors(scene, tmp_path, capsys):
    plain = tmp_path / "plain.xml"
    plain.write_text('<scene version="3.0.0"><shape type="sphere"/></scene>')
    assert main(["simulate", str(plain), "-o", str(tmp_path / "x.npz")]) == 2
    assert "no particle_deformation" in capsys.readouterr().err
    assert main(["simulate", str(scene), "-o", str(tmp_path / "x.txt")]) == 2
    assert "must end in .npz" in capsys.readouterr().err
    assert main(["simulate", str(scene), "-D", "stiffness=-1",
                 "-o", str(tmp_path / "x.npz")]) == 2
    assert "'stiffness' must be > 0" in capsys.readouterr().err
