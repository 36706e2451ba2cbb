"""A scene's first render traces the same kernel as its later renders.

``hypertexture_volpath`` builds its media's majorant grids (and emission tables) lazily, at
the first render.  Built inside :meth:`sample`, after Mitsuba had traced the sampler's
seeding and the camera rays, the build's evaluations split Dr.Jit's value numbering: that
render's kernel held a few literals twice, a kernel of its own (another hash) that the next
render did not reuse, so a scene compiled its render kernel twice (the CLI's two passes of
the cotton torus did).  The integrator now prepares its media before Mitsuba's trace."""

import drjit as dr
import mitsuba as mi
import pytest

from helpers import PERLIN, grid_scene, jit_kernels, medium_of, skin_medium, sphere_mesh


def _render_kernel(kernels):
    """The hash of the largest kernel of one render (the path tracer's)."""
    return max(kernels, key=kernels.get)


@pytest.fixture(scope="module")
def skin_scene():
    medium = skin_medium(sphere_mesh(), perturbation=PERLIN, alpha=0.5,
                         majorant_resolution=12)
    return grid_scene(medium, res=8, spp=2)


def test_first_render_traces_the_steady_kernel(skin_scene):
    assert medium_of(skin_scene).majorant_builds == 0       # the grid is built lazily
    first = jit_kernels(skin_scene, seed=1)[1]
    assert medium_of(skin_scene).majorant_builds == 1       # by the first render
    second = jit_kernels(skin_scene, seed=2)[1]
    third = jit_kernels(skin_scene, seed=3)[1]
    assert _render_kernel(second) == _render_kernel(third)
    assert _render_kernel(first) == _render_kernel(second), (
        "the first render's kernel differs from the steady one (an evaluation inside "
        f"its trace?): {first[_render_kernel(first)]} against "
        f"{second[_render_kernel(second)]} operations")
    assert medium_of(skin_scene).majorant_builds == 1       # not rebuilt


def test_direct_sample_calls_still_collect_the_media(skin_scene):
    """sample() without render() around it (the fit's own split of render_forward)
    collects the media itself."""
    integrator = skin_scene.integrator()
    assert integrator._media_ready is None                 # outside a render
    sensor = skin_scene.sensors()[0]
    with dr.suspend_grad():
        sampler, _ = integrator.prepare(sensor, 0, 2, integrator.aov_names())
        ray, _, _ = integrator.sample_rays(skin_scene, sensor, sampler)
        integrator._field = None
        L = integrator.sample(dr.ADMode.Primal, skin_scene, sampler, ray, None, None,
                              mi.Bool(True))[0]
        dr.eval(L)
    assert len(integrator._field) == 1
    assert dr.all(dr.isfinite(L), axis=None)


def test_scenes_load_on_one_thread_unless_asked(monkeypatch, tmp_path):
    """Mitsuba's parallel loader numbers emitters in the order its threads finish, and
    the render kernel bakes the environment emitter's id: the cotton torus got one of
    two kernels per fresh process (a kernel-cache miss in 1 of 6 to 2 of 5).  Our
    loader asks for one thread (the CLI, load_scene, load_file) unless told."""
    import mi_hypertex
    from mi_hypertex.scene import load_scene
    seen = []
    load = mi.load_file

    def spy(path, **kw):
        seen.append(kw.get("parallel", True))
        return load(path, **kw)

    monkeypatch.setattr(mi, "load_file", spy)
    path = tmp_path / "s.xml"
    path.write_text("<scene version='3.0.0'><emitter type='constant'/>"
                    "<emitter type='directional'><vector name='direction' value='0,-1,0'/>"
                    "</emitter><sensor type='perspective'><film type='hdrfilm'>"
                    "<integer name='width' value='4'/><integer name='height' value='4'/>"
                    "</film></sensor></scene>")
    mi_hypertex.load_file(path)
    load_scene(path, res=(2, 2))
    mi_hypertex.load_file(path, parallel=True)
    assert seen == [False, False, True]



def test_the_fits_primal_pass_traces_one_kernel_whether_or_not_it_builds_the_grid():
    """The fit's own primal pass (fit.objective._primal_pass: prepare, sample_rays,
    sample, no render() around) builds the grid where a step left it stale: that pass
    traced another kernel than a pass with the grid current, so a fit whose steps
    rebuild the grid only now and then alternated between two kernels (compiles)."""
    from types import SimpleNamespace

    from mi_hypertex.fit.objective import _primal_pass
    medium = skin_medium(sphere_mesh(), perturbation=PERLIN, alpha=0.5,
                         majorant_resolution=12)
    scene = grid_scene(medium, res=8, spp=2)
    obj = SimpleNamespace(integrator=scene.integrator(), scene=scene, spp=2)
    sensor = scene.sensors()[0]

    def kernels(seed):
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        try:
            dr.kernel_history()
            with dr.suspend_grad():
                L = _primal_pass(obj, sensor, seed)[5]
                dr.eval(L)
            history = dr.kernel_history()
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
        return {k["hash"]: k["operation_count"] for k in history
                if k["type"] == dr.KernelType.JIT}

    assert medium_of(scene).majorant_builds == 0
    building = kernels(1)                                   # builds the grid
    assert medium_of(scene).majorant_builds == 1
    steady = kernels(2)
    assert _render_kernel(building) == _render_kernel(steady), (
        f"{building[_render_kernel(building)]} against "
        f"{steady[_render_kernel(steady)]} operations")
