"""The one normal estimator: the unit normal of a 2-D point scatter from its second moments.

Callers differ only in which neighbourhood the moments sum over (the k nearest survey points,
or a box of grid cells for the paper's reference field); the estimate is this one.
"""

from __future__ import annotations

import numpy as np

from roompose.core.types import FloatArray


def scatter_normals(sxx: FloatArray, sxy: FloatArray, syy: FloatArray) -> FloatArray:
    """Unit normals (N, 2) of N 2x2 scatters [[sxx sxy] [sxy syy]] (each (N,)).

    The direction of largest spread of a symmetric 2x2 matrix in closed form; the normal is
    perpendicular to it (its sign is arbitrary).
    """
    phi = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    return np.column_stack([-np.sin(phi), np.cos(phi)])
