"""`hypertexture_volpath` with a user's own Python medium whose coefficient call has a side
effect (a scatter: a histogram, a counter), as Mitsuba's own `volpath` and `prbvolpath`
render it.

The integrator's loops are nested (a shadow ray or an emission ray inside the path loop).
Before, ``@dr.syntax`` took the scene and the integrator into every loop's state, so the
nested loop traversed the whole scene at its start, met the user medium's histogram,
already written by a scatter in the enclosing loop, and failed ("remains dirty despite an
attempt to evaluate it"); the loops now exclude them (read-only, nothing of them changes
in a loop)."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest



class _Histogram(mi.Medium):
    """A user's medium: its nested medium's coefficients, and on the side a histogram
    of the heights it was sampled at (8 bins over [-1, 1], a scatter per lane)."""

    BINS = 8

    def __init__(self, props):
        mi.Medium.__init__(self, props)
        self.inner = props.get("inner")
        self.m_is_homogeneous = False
        self.m_has_spectral_extinction = False
        self.heights = dr.zeros(mi.UInt32, self.BINS)

    def get_majorant(self, mei, active=True):
        return self.inner.get_majorant(mei, active)

    def intersect_aabb(self, ray):
        return self.inner.intersect_aabb(ray)

    def get_scattering_coefficients(self, mei, active=True):
        b = mi.UInt32(dr.clip((mei.p.y + 1.0) * (0.5 * self.BINS), 0, self.BINS - 1))
        dr.scatter_add(self.heights, mi.UInt32(1), b, active)
        return self.inner.get_scattering_coefficients(mei, active)

    def traverse(self, cb):
        pass


mi.register_medium("test_histogram_medium", lambda props: _Histogram(props))


def _scene(integrator, emitting):
    """A histogram-taking wrapper around a heterogeneous medium (a constant grid) in a cube,
    beside a fire-like emitting hypertexture (so the emission sampling's loop runs too)
    or a scattering one, lit by a point light."""
    grid = mi.VolumeGrid(np.full((4, 4, 4, 1), 1.0, dtype=np.float32))
    fire = {"type": "hypertexture", "skeleton": "point 0 0 0", "alpha": 0.5,
            "boundary": {"type": "sphere", "radius": 0.6}, "density": 4.0,
            "perturbation": {"type": "noise", "basis": "perlin", "frequency": 3.0}}
    if emitting:
        fire.update(albedo=0.15, temperature_skeleton=1800.0, temperature_boundary=900.0,
                    emission_scale=0.5)
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": integrator, "max_depth": 4},
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": mi.ScalarTransform4f().look_at([0, 0.5, 5], [0, 0, 0],
                                                              [0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 12, "height": 12,
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 4}},
        "light": {"type": "point", "position": [2.0, 3.0, 3.0],
                  "intensity": {"type": "rgb", "value": 20.0}},
        "fire": {"type": "sphere", "radius": 1.0, "to_world":
                 mi.ScalarTransform4f().translate([-1.0, 0.0, 0.0]),
                 "bsdf": {"type": "null"}, "interior": fire},
        "box": {"type": "cube", "to_world": mi.ScalarTransform4f().translate([1.2, 0.0, 0.0])
                .scale(0.6), "bsdf": {"type": "null"},
                "interior": {"type": "test_histogram_medium",
                             "inner": {"type": "heterogeneous",
                                       "sigma_t": {"type": "gridvolume", "grid": grid},
                                       "albedo": 0.8, "scale": 2.0}}},
    })


def _histogram(scene):
    medium = next(s.interior_medium() for s in scene.shapes()
                  if isinstance(s.interior_medium(), _Histogram))
    return np.array(medium.heights)


@pytest.mark.parametrize("emitting", [False, True], ids=["scattering", "emitting"])
def test_a_side_effect_in_a_user_medium_renders_as_in_mitsubas_volpath(emitting):
    ours = _scene("hypertexture_volpath", emitting)
    img = np.array(mi.render(ours, spp=4, seed=3))
    assert np.isfinite(img).all()
    ours_h = _histogram(ours)
    theirs = _scene("volpath", emitting)
    mi.render(theirs, spp=4, seed=3)
    theirs_h = _histogram(theirs)
    # the user's side effect ran: its medium was sampled on the camera rays, the shadow
    # rays (and the emission rays) crossing the box
    assert ours_h.sum() > 0 and theirs_h.sum() > 0
