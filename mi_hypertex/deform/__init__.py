"""Animated deformation (paper §3): particles in H, mass-spring time stepping, and the
smooth inverse deformation Ω⁻¹ the field applies before projecting.

The public entry is :class:`ParticleDeformation`; the ``particle_deformation`` texture
plugin (``mi_hypertex.plugins.deformation``) wraps it for scenes.
"""

from .dynamics import SCHEMES as SCHEMES
from .dynamics import UnstableSchemeError as UnstableSchemeError
from .inverse import ParticleGrid as ParticleGrid
from .model import MODES as MODES
from .model import PARAMS as PARAMS
from .model import ParticleDeformation as ParticleDeformation
from .particles import MODULATIONS as MODULATIONS
