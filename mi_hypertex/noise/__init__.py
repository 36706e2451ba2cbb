"""Solid noise: lattice hashing, Perlin and Worley bases, fractal sums, analytic gradients
and proven Lipschitz bounds.  The perturbation function Φ of the paper (§2.1).

The public entry is :class:`SolidNoise`; the ``noise`` texture plugin
(``mi_hypertex.plugins.noise_texture``) wraps it for scenes.
"""

from ._fractal import FRACTALS as FRACTALS
from ._interval import box_interval as box_interval
from ._interval import INTERVAL_PARAMS as NOISE_INTERVAL_PARAMS
from ._perlin import PERLIN_LIPSCHITZ as PERLIN_LIPSCHITZ
from ._solid import BASES as BASES
from ._solid import MAX_OCTAVES as MAX_OCTAVES
from ._solid import PARAM_RANGES as PARAM_RANGES
from ._solid import NoiseParams as NoiseParams
from ._solid import SolidNoise as SolidNoise
from ._worley import WORLEY_FEATURES as WORLEY_FEATURES
from ._worley import WORLEY_JITTER as WORLEY_JITTER
from ._worley import WORLEY_LIPSCHITZ as WORLEY_LIPSCHITZ
