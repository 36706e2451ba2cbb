"""Plugin registration: every variant change re-registers, importing twice is harmless;
the re-registered plugins render a closed form (transmittance of a linear ball) in an
RGB and a spectral variant."""

import os
import subprocess
import sys
import textwrap


def test_variant_change_reregisters_in_a_fresh_process():
    code = textwrap.dedent("""
        import sys
        import numpy as np
        import mitsuba as mi
        import mi_hypertex
        import mi_hypertex as again          # idempotent
        import importlib; importlib.reload(again.plugins)
        sys.path.insert(0, %r)
        from helpers import linear_ball_depth, pixel_impact
        RES, SPP, DENSITY = 8, 256, 2.0
        def render(seed=0):
            # an absorbing linear ball (alpha 0: the noise changes nothing) seen by an
            # orthographic camera: each pixel is the emitter times exp(-tau), closed form
            scene = mi.load_dict({
                'type': 'scene', 'integrator': {'type': 'volpath'},
                'sensor': {'type': 'orthographic',
                           'to_world': mi.ScalarTransform4f().scale([1.6, 1.6, 1]),
                           'film': {'type': 'hdrfilm', 'width': RES, 'height': RES,
                                    'rfilter': {'type': 'box'}}},
                'emitter': {'type': 'constant'},
                'c': {'type': 'cube', 'bsdf': {'type': 'null'}, 'to_world':
                      mi.ScalarTransform4f().translate([0, 0, 3]).scale(1.5),
                      'interior': {'type': 'hypertexture', 'boundary': {'type': 'sphere',
                                   'center': [0, 0, 3]}, 'skeleton': 'point 0 0 3',
                                   'perturbation': {'type': 'noise'}, 'alpha': 0.0,
                                   'albedo': 0.0, 'density': DENSITY}}})
            img = np.array(mi.render(scene, spp=SPP, seed=seed))[..., :3]
            return img.mean(-1)
        expected = np.exp(-linear_ball_depth(pixel_impact(RES, 1.6), 1.0, DENSITY)).mean(-1)
        outside = expected == 1.0            # pixels wholly beside the ball: the emitter
        def check(img, name, per_pixel):
            assert np.all(np.isfinite(img)), name
            t = img / img[outside].mean()    # spectral variants scale the emitter
            if per_pixel:                    # RGB: 0/1 samples, binomial standard errors
                se = np.sqrt(np.maximum(expected * (1 - expected), 1e-3) / SPP)
                z = (t - expected) / se
                assert np.abs(z).max() < 5, (name, np.round(z, 1))
            ball = ~outside                  # spectral: wavelength noise, compare means
            assert abs(t[ball].mean() / expected[ball].mean() - 1) < 0.03, name
            assert t[ball].mean() < 0.8 * t[outside].mean(), name
        first = mi.variant()
        a = render()
        check(a, first, True)
        mi.set_variant('llvm_ad_spectral')    # a variant change registers again
        check(render(seed=1), 'llvm_ad_spectral', False)
        mi.set_variant(first)
        c = render()
        assert np.allclose(a, c)             # the same variant, seed and scene again
        print('ok', first)
    """ % os.path.dirname(os.path.abspath(__file__)))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.startswith("ok")
