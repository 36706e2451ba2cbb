"""Plugin registration: every variant change re-registers, importing twice is harmless."""

import subprocess
import sys
import textwrap


def test_variant_change_reregisters_in_a_fresh_process():
    code = textwrap.dedent("""
        import numpy as np
        import mitsuba as mi
        import mi_hypertex
        import mi_hypertex as again          # idempotent
        import importlib; importlib.reload(again.plugins)
        def render():
            scene = mi.load_dict({
                'type': 'scene', 'integrator': {'type': 'volpath'},
                'sensor': {'type': 'orthographic',
                           'film': {'type': 'hdrfilm', 'width': 8, 'height': 8}},
                'emitter': {'type': 'constant'},
                'c': {'type': 'cube', 'bsdf': {'type': 'null'}, 'to_world':
                      mi.ScalarTransform4f().translate([0, 0, 3]).scale(1.5),
                      'interior': {'type': 'hypertexture', 'boundary': {'type': 'sphere',
                                   'center': [0, 0, 3]}, 'skeleton': 'point 0 0 3',
                                   'perturbation': {'type': 'noise'}, 'density': 2.0}}})
            return np.array(mi.render(scene, spp=4))
        first = mi.variant()
        a = render()
        mi.set_variant('llvm_ad_spectral')    # a variant change registers again
        b = render()
        mi.set_variant(first)
        c = render()
        assert np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.allclose(a, c)
        print('ok', first)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.startswith("ok")
