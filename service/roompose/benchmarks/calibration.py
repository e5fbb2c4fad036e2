"""How well a localizer's own confidence separates right poses from wrong ones (issue 11).

Two questions a user of the pose asks, answered from (reported quality, reported covariance,
true error) triples gathered over real logs:

- does a higher ``quality`` mean a better pose? Per quality band, how many poses and what share
  of them are wrong; and the AUC: the probability that a right pose (within ``wrong_m``) has a
  higher quality than a wrong one (0.5 = the score says nothing, 1.0 = it separates them);
- is the covariance honest? The share of poses whose position error lies inside the
  covariance's 95 % ellipse (Mahalanobis² ≤ 5.99 for two degrees of freedom); the reference
  poses have errors of their own (SLAM-corrected logs: ~1-2 cm), so a tight covariance on a
  good pose can fall outside it without being wrong.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from roompose.core.types import FloatArray

#: χ²(2) at 95 %: the position error inside the covariance's 95 % ellipse.
CHI2_2D_95 = 5.991
#: Quality bands reported (lower edges; the last band includes 1.0).
BANDS = (0.0, 0.2, 0.4, 0.6, 0.8)


@dataclass(frozen=True, slots=True)
class Band:
    """Poses whose quality lies in [lo, hi)."""

    lo: float
    hi: float
    n: int
    wrong_pct: float
    median_mm: float


@dataclass(frozen=True, slots=True)
class Calibration:
    """The separation figures of one set of poses."""

    n: int
    n_wrong: int
    auc: float
    """P(quality of a right pose > quality of a wrong one); ties count half; nan without both."""
    bands: tuple[Band, ...]
    inside_95_pct: float
    """Share of poses with a finite covariance whose position error is inside its 95 % ellipse."""

    def as_dict(self) -> dict[str, object]:
        return {
            "n": self.n, "n_wrong": self.n_wrong, "auc": self.auc, "inside_95_pct": self.inside_95_pct,
            "bands": [{"lo": b.lo, "hi": b.hi, "n": b.n, "wrong_pct": b.wrong_pct, "median_mm": b.median_mm}
                      for b in self.bands],
        }


def auc(scores_right: FloatArray, scores_wrong: FloatArray) -> float:
    """Mann–Whitney AUC of ``scores_right`` (n,) over ``scores_wrong`` (m,); ties count half.

    Every pair is compared (n x m booleans): the wrong poses of a benchmark are a few dozen.
    """
    if scores_right.size == 0 or scores_wrong.size == 0:
        return float("nan")
    r, w = scores_right[:, None], scores_wrong[None, :]
    return float(np.mean((r > w) + 0.5 * (r == w)))


@dataclass(frozen=True, slots=True)
class PoseSample:
    """One reported pose against the truth."""

    quality: float
    error_xy_m: FloatArray
    """(2,): reported minus true position, room frame."""
    cov_xy: FloatArray | None
    """(2, 2): the reported position covariance, if any."""


def calibrate(samples: Sequence[PoseSample], wrong_m: float) -> Calibration:
    """Separation figures of ``samples``; a pose further than ``wrong_m`` from the truth is wrong."""
    q = np.array([s.quality for s in samples], dtype=float)
    e = np.array([float(np.hypot(*s.error_xy_m)) for s in samples], dtype=float)
    wrong = e > wrong_m
    bands = []
    for k, lo in enumerate(BANDS):
        last = k + 1 == len(BANDS)
        hi = 1.0 if last else BANDS[k + 1]
        sel = (q >= lo) & ((q <= hi) if last else (q < hi))
        nb = int(sel.sum())
        bands.append(Band(lo, hi, nb, 100.0 * float(wrong[sel].mean()) if nb else float("nan"),
                          1000.0 * float(np.median(e[sel])) if nb else float("nan")))
    inside = n_cov = 0
    for s in samples:
        if s.cov_xy is None or not np.all(np.isfinite(s.cov_xy)):
            continue
        try:
            m2 = float(s.error_xy_m @ np.linalg.solve(s.cov_xy, s.error_xy_m))
        except np.linalg.LinAlgError:
            continue
        n_cov += 1
        inside += m2 <= CHI2_2D_95
    return Calibration(
        n=int(q.size), n_wrong=int(wrong.sum()), auc=auc(q[~wrong], q[wrong]), bands=tuple(bands),
        inside_95_pct=100.0 * inside / n_cov if n_cov else float("nan"),
    )
