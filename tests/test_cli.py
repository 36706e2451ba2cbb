"""The command line (`mi-hypertex render`, `info`), scene loading and the LLVM guard.

Scenes here use only Mitsuba's own plugins (a diffuse sphere under a constant emitter),
16×16 pixels and a few samples, so each test takes well under a few seconds.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

from helpers import AOV_SCENE, CLI_SCENE as SCENE, exr_channels

import mitsuba as mi

import mi_hypertex
from mi_hypertex.cli import main
from mi_hypertex.images import to_srgb8
from mi_hypertex.scene import ClippedMediumWarning, SceneError, check_scene, clean_message



@pytest.fixture
def scene_xml(tmp_path):
    path = tmp_path / "tiny.xml"
    path.write_text(SCENE)
    return path




def read_exr(path) -> np.ndarray:
    channels = exr_channels(path)
    assert set(channels) == {"R", "G", "B"}
    return np.stack([channels[c] for c in "RGB"], axis=-1)


def read_png(path) -> np.ndarray:
    import imageio.v3 as iio
    return iio.imread(str(path))


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


# --------------------------------------------------------------------------- render
def test_render_writes_exr_and_png(scene_xml, tmp_path, capsys):
    out = tmp_path / "out" / "tiny.exr"
    code, stdout, err = run_cli(capsys, "render", scene_xml, "-o", out, "-q")
    assert code == 0, err
    img = read_exr(out)
    assert img.shape == (16, 16, 3)
    assert np.all(np.isfinite(img))
    assert 0.05 < img.mean() < 2.0          # a lit sphere on a white background
    png = read_png(out.with_suffix(".png"))
    assert png.shape == (16, 16, 3) and png.dtype == np.uint8
    assert str(out) in stdout and " s" in stdout


def test_define_res_spp_passes(scene_xml, tmp_path, capsys):
    one, two = tmp_path / "one.exr", tmp_path / "two.exr"
    assert run_cli(capsys, "render", scene_xml, "-o", one, "-q", "--seed", "3")[0] == 0
    code, _, err = run_cli(capsys, "render", scene_xml, "-o", two, "-q", "--seed", "3",
                           "-D", "radiance=2")
    assert code == 0, err
    a, b = read_exr(one), read_exr(two)
    # Same seed, the light doubled: every pixel doubles (the transport is linear).
    assert np.allclose(b, 2 * a, rtol=1e-4, atol=1e-6)

    res = tmp_path / "res.exr"
    code, _, err = run_cli(capsys, "render", scene_xml, "-o", res, "-q", "--res", "24x8",
                           "--spp", "6", "--passes", "3")
    assert code == 0, err
    img = read_exr(res)
    assert img.shape == (8, 24, 3) and np.all(np.isfinite(img))
    assert read_png(res.with_suffix(".png")).shape == (8, 24, 3)


def test_passes_average_like_one_render(scene_xml, tmp_path, capsys):
    # The sphere's centre pixels: mean of 2 passes x 8 spp ~ one pass of 16 spp.
    a, b = tmp_path / "a.exr", tmp_path / "b.exr"
    assert run_cli(capsys, "render", scene_xml, "-o", a, "-q", "--spp", "16")[0] == 0
    assert run_cli(capsys, "render", scene_xml, "-o", b, "-q", "--spp", "16",
                   "--passes", "2")[0] == 0
    ca, cb = read_exr(a)[6:10, 6:10].mean(), read_exr(b)[6:10, 6:10].mean()
    assert abs(ca - cb) < 0.1 * ca


@pytest.mark.parametrize("argv, needle", [
    (["-D", "radiance"], "expected name=value"),
    (["-D", "=3"], "expected name=value"),
    (["-D", "nosuch=3"], "nosuch"),
    (["-D", "radiance=abc"], "abc"),
    (["--res", "16"], "WxH"),
    (["--spp", "0"], "positive"),
    (["--passes", "9", "--spp", "4"], "passes"),
])
def test_bad_arguments_exit_2(scene_xml, tmp_path, capsys, argv, needle):
    code, _, err = run_cli(capsys, "render", scene_xml, "-o", tmp_path / "x.exr", "-q", *argv)
    assert code == 2
    assert "error" in err and needle in err
    assert "Traceback" not in err


def test_missing_file_and_res_on_any_scene(tmp_path, capsys):
    code, _, err = run_cli(capsys, "render", tmp_path / "nope.xml", "-o", tmp_path / "x.exr")
    assert code == 2 and "mi-hypertex: error:" in err and "not found" in err
    assert "bundled scenes" in err and "fur_ball" in err
    assert "Traceback" not in err

    # --res on a scene without resx/resy: the film's size, through mi.traverse; the
    # image is that of a film declared at that size (same seed: the same pixels)
    fixed = tmp_path / "fixed.xml"
    fixed.write_text(SCENE.replace("$resx", "16").replace("$resy", "16")
                     .replace('  <default name="resx" value="16"/>\n', "")
                     .replace('  <default name="resy" value="16"/>\n', ""))
    code, _, err = run_cli(capsys, "render", fixed, "-o", tmp_path / "x.exr", "--res", "12x8",
                           "-q")
    assert code == 0, err
    native = tmp_path / "native.xml"
    native.write_text(fixed.read_text().replace('value="16"/>\n      <integer name="height" '
                                                'value="16"', 'value="12"/>\n      <integer '
                                                'name="height" value="8"'))
    assert 'value="12"' in native.read_text()
    assert run_cli(capsys, "render", native, "-o", tmp_path / "n.exr", "-q")[0] == 0
    a, b = read_exr(tmp_path / "x.exr"), read_exr(tmp_path / "n.exr")
    assert a.shape == (8, 12, 3) and np.allclose(a, b, atol=1e-6)




def test_exr_keeps_alpha_and_aovs(tmp_path, capsys):
    scene = tmp_path / "aov.xml"
    scene.write_text(AOV_SCENE)
    out = tmp_path / "aov.exr"
    code, stdout, err = run_cli(capsys, "render", scene, "-o", out, "-q", "--spp", "8",
                                "--passes", "2")
    assert code == 0, err
    ch = exr_channels(out)
    assert {"R", "G", "B", "A", "dd.y.T", "nn.X", "nn.Y", "nn.Z"} <= set(ch), set(ch)
    # alpha: 1 on the sphere, 0 on the background (emitters hidden)
    assert ch["A"][8, 8] == pytest.approx(1.0) and ch["A"][0, 0] == pytest.approx(0.0)
    # depth: the sphere's front is 3 units from the camera at z = 4; normals are unit
    assert 2.9 < ch["dd.y.T"][8, 8] < 3.1 and ch["dd.y.T"][0, 0] == 0
    n = np.stack([ch["nn.X"], ch["nn.Y"], ch["nn.Z"]], -1)[8, 8]
    assert np.linalg.norm(n) == pytest.approx(1.0, abs=0.02) and n[2] > 0.9
    assert read_png(out.with_suffix(".png")).shape == (16, 16, 3)


def test_png_jpg_output_and_folders(scene_xml, tmp_path, capsys):
    png = tmp_path / "only.png"
    assert run_cli(capsys, "render", scene_xml, "-o", png, "-q", "--seed", "1")[0] == 0
    assert read_png(png).shape == (16, 16, 3) and not png.with_suffix(".exr").exists()
    exr = tmp_path / "ref.exr"
    assert run_cli(capsys, "render", scene_xml, "-o", exr, "-q", "--seed", "1")[0] == 0
    assert np.array_equal(read_png(png), to_srgb8(read_exr(exr)))    # tonemapped as the EXR
    jpg = tmp_path / "only.jpg"
    assert run_cli(capsys, "render", scene_xml, "-o", jpg, "-q")[0] == 0
    assert read_png(jpg).shape == (16, 16, 3)
    # several scenes: -o is a folder, one <stem>.exr each
    other = tmp_path / "other.xml"
    other.write_text(SCENE)
    folder = tmp_path / "renders"
    code, stdout, err = run_cli(capsys, "render", scene_xml, other, "-o", folder, "-q")
    assert code == 0, err
    assert {p.name for p in folder.iterdir()} == {"tiny.exr", "tiny.png", "other.exr",
                                                   "other.png"}
    code, _, err = run_cli(capsys, "render", scene_xml, other, "-o", tmp_path / "x.exr")
    assert code == 2 and "must be a folder" in err
    code, _, err = run_cli(capsys, "render", scene_xml, "-o", tmp_path / "x.tiff")
    assert code == 2 and ".exr, .png or .jpg" in err


def test_sensor_variant_and_threads_flags(tmp_path, capsys, monkeypatch):
    from mi_hypertex._env import VARIANT_ENV
    monkeypatch.setenv(VARIANT_ENV, mi.variant())           # -m sets it: restored after
    two = SCENE.replace("</scene>", """  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 0, 40" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="4"/></film>
  </sensor>
</scene>""")
    scene = tmp_path / "two.xml"
    scene.write_text(two)
    a, b = tmp_path / "a.exr", tmp_path / "b.exr"
    assert run_cli(capsys, "render", scene, "-o", a, "-q")[0] == 0
    code, _, err = run_cli(capsys, "render", scene, "-o", b, "-q", "-s", "1",
                           "-m", mi.variant(), "-t", "1")
    assert code == 0, err
    assert read_exr(a).shape == (16, 16, 3) and read_exr(b).shape == (4, 8, 3)
    code, _, err = run_cli(capsys, "render", scene, "-o", b, "-s", "2")
    assert code == 2 and "2 sensor(s)" in err
    code, _, err = run_cli(capsys, "render", scene, "-o", b, "-m", "no_such_variant")
    assert code == 2 and "no_such_variant" in err
    code, _, err = run_cli(capsys, "render", scene, "-o", b, "-t", "0")
    assert code == 2 and "threads" in err


def test_bundled_scene_by_name_and_local_file_wins(tmp_path, capsys, monkeypatch):
    from mi_hypertex.resources import find_scene, scenes_dir
    monkeypatch.chdir(tmp_path)
    assert find_scene("fur_ball") == scenes_dir() / "fur_ball.xml"
    assert find_scene("fur_ball.xml") == scenes_dir() / "fur_ball.xml"
    (tmp_path / "fur_ball.xml").write_text(SCENE)
    assert find_scene("fur_ball.xml").resolve() == (tmp_path / "fur_ball.xml").resolve()
    code, _, err = run_cli(capsys, "render", "fur_ball.xml", "-o", "local.exr", "-q")
    assert code == 0, err                                 # the local tiny scene rendered
    assert read_exr(tmp_path / "local.exr").shape == (16, 16, 3)


def test_error_in_a_real_process_has_no_traceback(tmp_path):
    env = dict(os.environ, MI_HYPERTEX_VARIANT=mi.variant())
    p = subprocess.run([sys.executable, "-m", "mi_hypertex.cli", "render",
                        str(tmp_path / "missing.xml"), "-o", str(tmp_path / "x.exr")],
                       capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().startswith("mi-hypertex: error:") and "Traceback" not in p.stderr


def test_info(capsys):
    code, out, err = run_cli(capsys, "info")
    assert code == 0, err
    assert "mitsuba" in out and "LLVM" in out and mi.variant() in out


# ---------------------------------------------------------------- scene loading
@pytest.fixture
def bbox_medium():
    """Register a throwaway Python medium whose ``bbox()`` is the cube [-r, r]^3."""

    class BoxMedium(mi.Medium):
        def __init__(self, props):
            super().__init__(props)
            self.m_is_homogeneous = False
            self.m_has_spectral_extinction = False
            self.r = props.get("r", 1.0)
            if self.r <= 0:
                raise ValueError(f"test_bbox_medium: 'r' must be > 0, got {self.r}")

        def bbox(self):
            return mi.ScalarBoundingBox3f([-self.r] * 3, [self.r] * 3)

        def traverse(self, callback):
            pass

        def parameters_changed(self, keys=[]):
            pass

        def to_string(self):
            return f"BoxMedium[r={self.r}]"

    mi.register_medium("test_bbox_medium", BoxMedium)
    return "test_bbox_medium"


def test_python_medium_survives_interior_medium(bbox_medium):
    scene = mi_hypertex.load_dict({"type": "scene", "ball": {
        "type": "sphere", "interior": {"type": bbox_medium, "r": 0.5}}})
    medium = scene.shapes()[0].interior_medium()
    assert type(medium).__name__ == "BoxMedium" and medium.r == 0.5
    assert medium.bbox().max[0] == 0.5


def test_check_scene_warns_when_medium_is_clipped(bbox_medium, tmp_path):
    def scene(container_radius, r):
        return {"type": "scene", "ball": {"type": "sphere", "radius": container_radius,
                                          "interior": {"type": bbox_medium, "r": r}}}

    with pytest.warns(ClippedMediumWarning, match=r"'ball'.*clipped"):
        mi_hypertex.load_dict(scene(1.0, 2.0))
    s = mi_hypertex.load_dict(scene(1.0, 2.0), check=False)
    with pytest.warns(ClippedMediumWarning, match=r"shape bbox .*medium bbox"):
        assert len(check_scene(s)) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_scene(mi_hypertex.load_dict(scene(1.0, 1.0))) == []   # touching
        assert check_scene(mi_hypertex.load_dict(scene(3.0, 2.0))) == []
        plain = mi_hypertex.load_dict({"type": "scene", "b": {
            "type": "sphere", "interior": {"type": "homogeneous"}}})
        assert check_scene(plain) == []                  # Mitsuba's media: no bbox()

    xml = tmp_path / "clipped.xml"
    xml.write_text(textwrap.dedent(f"""\
        <scene version="3.0.0">
          <default name="r" value="2"/>
          <medium type="{bbox_medium}" id="fog"><float name="r" value="$r"/></medium>
          <shape type="cube" id="box"><ref id="fog" name="interior"/></shape>
        </scene>"""))
    with pytest.warns(ClippedMediumWarning, match=r"'box'.*'fog'"):
        mi_hypertex.load_file(xml)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mi_hypertex.load_file(xml, {"r": "0.9"})


def test_plugin_errors_become_scene_errors(bbox_medium, tmp_path, capsys):
    with pytest.raises(SceneError) as e:
        mi_hypertex.load_dict({"type": "scene", "b": {
            "type": "sphere", "interior": {"type": bbox_medium, "r": -1.0}}})
    msg = str(e.value)
    assert "ValueError: test_bbox_medium: 'r' must be > 0" in msg
    assert "Traceback" not in msg and ".cpp:" not in msg

    xml = tmp_path / "bad.xml"
    xml.write_text(f'<scene version="3.0.0"><sensor type="perspective"/><shape type="sphere">'
                   f'<medium type="{bbox_medium}" name="interior"><float name="r" '
                   f'value="-1"/></medium></shape></scene>')
    code, _, err = run_cli(capsys, "render", xml, "-o", tmp_path / "bad.exr", "-q")
    assert code == 2 and "'r' must be > 0" in err and "Traceback" not in err


def test_clean_message():
    raw = ('[parser.cpp:1718] At a.xml (line 1, col 5): failed: Traceback (most recent '
           'call last):\n  File "x.py", line 3, in f\n    g()\nTypeError: bad\nsecond line')
    assert clean_message(raw) == "At a.xml (line 1, col 5): failed: TypeError: bad\nsecond line"


def test_srgb_encoding():
    x = np.array([[[0.0, 0.5, 1.0], [np.nan, 4.0, -1.0]]])
    assert to_srgb8(x).tolist() == [[[0, 188, 255], [0, 255, 0]]]


# ------------------------------------------------------------------- LLVM guard
LLVM15 = "/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1"


@pytest.mark.skipif(not os.path.exists(LLVM15), reason=f"{LLVM15} not installed")
def test_old_llvm_is_refused_without_abort():
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=LLVM15, MI_HYPERTEX_VARIANT="llvm_ad_rgb")
    p = subprocess.run([sys.executable, "-c", "import mi_hypertex"], capture_output=True,
                       text=True, env=env, timeout=120)
    assert p.returncode not in (0, -6, 134), (p.returncode, p.stderr)
    assert not re.search(r"^LLVM ERROR", p.stderr, re.M)   # what the abort prints
    assert "LLVMError" in p.stderr and "libllvm19" in p.stderr


def test_images_accept_read_only_arrays(tmp_path):
    # Ray hands frames back as read-only arrays; mi.Bitmap needs writable ones
    from mi_hypertex.images import Image, read_image, write_render
    a = np.linspace(0, 1, 4 * 5 * 3, dtype=np.float32).reshape(4, 5, 3)
    a.setflags(write=False)
    exr, png = write_render(tmp_path / "ro.exr", Image(a))
    assert np.array_equal(read_image(exr).pixels, a) and png.exists()
