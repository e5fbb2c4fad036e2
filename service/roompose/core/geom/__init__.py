"""The numeric core's one geometry stack.

- :mod:`.se2`: poses (x, y, theta), compose / inverse / between, transforms of (N, 2) points;
- :mod:`.twist`: the SE(2) exponential and logarithm of a constant body twist;
- :mod:`.solve`: the symmetric 3x3 solver of every 3-parameter fit's normal equations;
- :mod:`.normals`: the unit normal of a point scatter.

Motion de-skew of a whole scan (a flat kernel built on the exponential) is ``core.deskew``.
"""

from roompose.core.geom.normals import scatter_normals
from roompose.core.geom.se2 import (
    between,
    compose,
    compose_jacobian_left,
    compose_jacobian_right,
    fit_se2,
    inverse,
    points_into,
    rot,
    rotate_points,
    transform_points,
)
from roompose.core.geom.solve import Sym3, inv_sym3, solve_sym3, sym3
from roompose.core.geom.twist import advance, exp_se2, log_se2, twist_between, twist_between_floats

__all__ = [
    "Sym3",
    "advance",
    "between",
    "compose",
    "compose_jacobian_left",
    "compose_jacobian_right",
    "exp_se2",
    "fit_se2",
    "inv_sym3",
    "inverse",
    "log_se2",
    "points_into",
    "rot",
    "rotate_points",
    "scatter_normals",
    "solve_sym3",
    "sym3",
    "transform_points",
    "twist_between",
    "twist_between_floats",
]
