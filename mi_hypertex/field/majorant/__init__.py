"""Majorant grids (issue 6 §3): coarse grids of proved per-cell upper bounds of σt for the
field media, traversed with ``drjit.dda`` so delta/ratio tracking takes long steps
through empty space.  The proofs are in :mod:`._bounds`, the grid and its traversal in
:mod:`._grid`, the empirical check in :mod:`._verify` (the reference trackers the tests
compare the integrator's tracking against are in ``tests/reference_tracking.py``)."""

from ._bounds import W_MARGIN as W_MARGIN
from ._bounds import PHI_MARGIN as PHI_MARGIN
from ._bounds import fingerprint as fingerprint
from ._bounds import MAX_SLACK as MAX_SLACK
from ._bounds import SLACK_FLOOR as SLACK_FLOOR
from ._bounds import box_holds as box_holds
from ._bounds import interval_params as interval_params
from ._bounds import parameter_box as parameter_box
from ._bounds import parameter_values as parameter_values
from ._grid import BUDGET as BUDGET
from ._grid import MAX_RESOLUTION as MAX_RESOLUTION
from ._grid import MajorantGrid as MajorantGrid
from ._grid import build_majorant_grid as build_majorant_grid
from ._grid import build_w_upper as build_w_upper
from ._grid import WUpperGrid as WUpperGrid
from ._verify import MajorantCheck as MajorantCheck
from ._verify import verify_majorant as verify_majorant
