"""The real-data protocol (issue 11, docs/realdata.md) on a short slice of each shared CARMEN log.

Per log: the first ``SLICE`` FLASER lines; the map from their even scans at the logged poses;
the odd scans localized in sequence from the first odd scan's logged pose, with the synthetic
odometry of the benchmark (2 % scale, 0.5°/m bias, white noise; fixed seed) over every odd
scan of the slice, and without odometry over the first ``NO_ODOM_SCANS`` of them (the search
without a motion prior costs ~100x more per scan). ``roompose bench --only realdata`` runs the
same protocol on the whole logs.

What is asserted is what must hold whatever the localizer's internals become: no scan reported
``tracking`` while more than 0.3 m off with odometry, median / p95 errors and the tracked share
with odometry within a margin of what was measured, and, without odometry, a share of wrong
``tracking`` no worse than measured. The measured figures and the margins are in ``MEASURED``.
"""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from roompose.benchmarks.calibration import PoseSample, calibrate
from roompose.benchmarks.realdata import (
    load_log,
    localize_sequence,
    protocol,
    regular_clock,
    synthetic_odometry,
    table,
)
from roompose.core.mapping import map_from_poses
from roompose.core.types import Pose2D

SLICE = 200  # FLASER lines read per log: 100 odd scans localized with odometry
NO_ODOM_SCANS = 30  # odd scans localized without odometry

LOGS = ("belgioioso", "csail", "edmonton", "fhw", "freiburg-101", "intel", "orebro", "seattle")


def _run(shared_dir: Path, name: str) -> dict[str, Any]:
    log = load_log(shared_dir / "data" / "carmen" / f"{name}-corrected.log.gz", SLICE)
    scans, poses = log.scans, log.poses
    room = map_from_poses(scans[0::2], poses[0::2], name)
    odo = synthetic_odometry(poses, [s.stamp_ms for s in scans])[1::2]
    odd, truth = scans[1::2], poses[1::2]
    c0 = time.process_time()
    with_odom = localize_sequence(room, odd, truth, odo)
    c1 = time.process_time()
    without = localize_sequence(room, odd[:NO_ODOM_SCANS], truth[:NO_ODOM_SCANS], None)
    c2 = time.process_time()
    fig = {
        "odo_scans": with_odom["scans"],
        "odo_tracking_pct": with_odom["tracking_pct"],
        "odo_wrong_pct": with_odom["tracking_wrong_pct"],
        "odo_median_mm": with_odom["median_mm"],
        "odo_p95_mm": with_odom["p95_mm"],
        "odo_coasting_pct": with_odom["coasting_pct"],
        "noodo_scans": without["scans"],
        "noodo_tracking_pct": without["tracking_pct"],
        "noodo_wrong_pct": without["tracking_wrong_pct"],
        "noodo_median_mm": without["median_mm"],
        "cpu_s": (c1 - c0, c2 - c1),
    }
    print(f"\n{name}: " + ", ".join(
        f"{k} {v:.1f}" if isinstance(v, float) else f"{k} {v}" for k, v in fig.items() if k != "cpu_s"
    ) + f", cpu {fig['cpu_s'][0]:.1f}+{fig['cpu_s'][1]:.1f} s")
    return fig


#: Measured on this slice with the localizer of the commit that last changed these rows (maps
#: that keep every filtered return, small scans annealing from a wide start, the covariance
#: floored by the map's stated accuracy, an 8 % rival margin without a motion prior: before
#: them edmonton tracked 72 % and fhw 76 % with odometry, orebro's p95 was 2.4 m); the runs are
#: deterministic (fixed seed, no time budget in the localizer); numpy's own SIMD kernels change
#: single frames (see the margins; the rows before these were the same with OpenBLAS's Haswell,
#: Sandybridge and Prescott kernels). Columns: with odometry (tracked %, wrong %, median mm,
#: p95 mm), without odometry (tracked %, wrong %, median mm). wrong % = reported ``tracking``
#: while > 0.3 m off, per scan of the run (100 scans with odometry, 30 without). Last
#: measured with the near-minimum refits after a gap (``RoomSearch.near_basins``): they made
#: right frames without odometry ``coasting`` on edmonton (90.0 -> 86.7 %), fhw (76.7 -> 73.3)
#: and freiburg-101 (96.7 -> 93.3); orebro's 60.0 % without odometry and the csail (22.2 mm)
#: and fhw (98.0 %, 110.6 mm) figures with odometry were stale: the tree before the refits
#: gave the same 63.3 %, 21.8 mm and 95.0 % / 122.5 mm as this one.
MEASURED: dict[str, tuple[float, float, float, float, float, float, float]] = {
    "belgioioso": (99.0, 0.0, 16.8, 53.9, 96.7, 0.0, 14.9),
    "csail": (99.0, 0.0, 21.8, 60.0, 96.7, 0.0, 14.3),
    "edmonton": (99.0, 0.0, 44.6, 96.8, 86.7, 0.0, 49.4),
    "fhw": (95.0, 0.0, 33.8, 122.5, 73.3, 0.0, 28.8),
    "freiburg-101": (99.0, 0.0, 21.4, 59.8, 93.3, 0.0, 17.6),
    "intel": (99.0, 0.0, 17.9, 42.0, 80.0, 0.0, 21.5),
    "orebro": (99.0, 0.0, 20.9, 59.8, 63.3, 0.0, 24.3),
    "seattle": (99.0, 0.0, 15.1, 37.2, 96.7, 0.0, 16.3),
}
#: Logs where the issue's integrity target (no wrong ``tracking``) does not hold on the slice
#: yet (none since the seeding search keeps near-tie basins and odometry bridges any gap).
TARGET_OPEN: set[str] = set()

_cache: dict[str, dict[str, Any]] = {}


def _figures(shared_dir: Path, name: str) -> dict[str, Any]:
    if name not in _cache:
        _cache[name] = _run(shared_dir, name)
    return _cache[name]


@pytest.mark.parametrize("name", LOGS)
def test_no_worse_than_measured(shared_dir: Path, name: str) -> None:
    """Regression bounds. Margins: the median may grow by 30 % + 3 mm (the logged poses are
    themselves SLAM estimates scattered by ~15 mm; the peer ICP's medians are 17-49 mm), the
    p95 by 50 % where it is below 0.3 m (above, it only says the slice has a failure, which the
    wrong-tracking bound covers), the tracked share may drop 8 points (8 scans of 100: fhw's
    was 76 % with numpy's AVX2 kernels and 70 % with its baseline ones, NPY_DISABLE_CPU_FEATURES
    =X86_V3, every other row the same), and not one more scan than measured may be reported
    ``tracking`` while > 0.3 m off. Without odometry (every frame a search after a gap, decided
    by a few matched points between near-ties) the slice is 30 scans and the kernels move more:
    fhw tracked 76.7 % with the AVX2 kernels and 56.7 % (6 scans fewer) with the baseline ones,
    its median 28.5 against 40.0 mm; so there the share may drop 7 scans and the median grow
    by 50 % + 3 mm. The wrong-tracking bound is the same whatever the kernels."""
    fig = _figures(shared_dir, name)
    trk, wrong, med, p95, n_trk, n_wrong, n_med = MEASURED[name]
    assert fig["odo_scans"] == SLICE // 2 and fig["noodo_scans"] == NO_ODOM_SCANS
    assert fig["odo_wrong_pct"] <= wrong + 0.05, fig  # + the rounding of the figures above
    assert fig["odo_median_mm"] <= 1.3 * med + 3.0, fig
    if p95 < 300.0:
        assert fig["odo_p95_mm"] <= 1.5 * p95, fig
    assert fig["odo_tracking_pct"] >= trk - 8.0, fig
    assert fig["noodo_wrong_pct"] <= n_wrong + 0.05, fig
    assert fig["noodo_median_mm"] <= 1.5 * n_med + 3.0, fig
    assert fig["noodo_tracking_pct"] >= n_trk - 100.0 * 7 / NO_ODOM_SCANS, fig  # 7 scans of 30


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.xfail(
        n in TARGET_OPEN, strict=True,
        reason="issue 11 target not met on the slice: remove the log from TARGET_OPEN once it holds"))
    for n in LOGS
])
def test_never_tracking_while_wrong(shared_dir: Path, name: str) -> None:
    """Issue 11's integrity target on the slice: with odometry and without, no scan is reported
    ``tracking`` while more than 0.3 m from the logged pose."""
    fig = _figures(shared_dir, name)
    assert fig["odo_wrong_pct"] == 0.0 and fig["noodo_wrong_pct"] == 0.0, fig


def test_a_view_whose_fit_has_a_second_minimum_nearby_is_not_vouched_for(shared_dir: Path) -> None:
    """The protocol swapped on orebro (another map of the same place: the map from the odd
    scans, the even ones localized without odometry; the first 26 of them). Even scan 25 looks
    along a corridor whose fronts repeat: its fit has a second minimum 0.29 m away that matches
    as many points (94 of 110), closer than the correlative search tells candidates apart, and
    the one the search reached is 0.39 m from the logged pose with a covariance of 2.4 cm. It
    was reported ``tracking``; the refits of ``RoomSearch.near_basins`` find the other minimum,
    so the covariance holds their spread and the frame is not vouched for."""
    log = load_log(shared_dir / "data" / "carmen" / "orebro-corrected.log.gz")
    scans, poses = log.scans, log.poses
    room = map_from_poses(scans[1::2], poses[1::2], "orebro")
    even, truth = scans[0::2][:26], poses[0::2][:26]
    wrong: list[tuple[int, float]] = []
    last: dict[str, Any] = {}

    def check(k: int, est: Any) -> None:
        if est.pose is None:
            return
        err = math.hypot(est.pose.x - truth[k].x, est.pose.y - truth[k].y)
        if est.status == "tracking" and err > 0.3:
            wrong.append((k, err))
        if k == 25:
            last.update(status=est.status, err=err, cov=est.covariance)

    localize_sequence(room, even, truth, None, on_estimate=check)
    assert not wrong, wrong
    assert last, "scan 25 had no pose"
    if last["err"] > 0.1:  # the reported uncertainty must reach that far
        assert math.sqrt(float(np.linalg.eigvalsh(last["cov"][:2, :2])[-1])) > 0.1, last


def test_the_swapped_protocol_localizes_the_other_half_against_its_own_poses(shared_dir: Path) -> None:
    """``roompose bench --only realdata --swapped``: the map from the odd scans, the even ones
    localized and scored against the even scans' logged poses (a score against the wrong half
    would be a scan's step off: 0.04-0.93 m between seattle's first 24 scans)."""
    log = load_log(shared_dir / "data" / "carmen" / "seattle-corrected.log.gz", 24)
    seen: list[tuple[str, int]] = []
    out = protocol(log, with_peer=False, swapped=True, on_estimate=lambda run, k, _: seen.append((run, k)))
    for run in ("no_odometry", "odometry"):
        assert out[run]["scans"] == 12 and [k for r, k in seen if r == run] == list(range(12))
        assert out[run]["median_mm"] < 50.0, out[run]
    assert table({"swapped": True, "logs": {}}).startswith("map: odd scans at their logged poses; even scans")


def test_synthetic_odometry_has_the_stated_errors() -> None:
    """A 100 m straight drive in 0.5 m steps: the odometry's own frame starts at (0, 0, 0), its
    length is 2 % long, and its heading drifts 0.5°/m (50° over 100 m) plus white noise
    (0.3° per step: ~4° over 200 steps, so the drift is far outside the noise)."""
    poses = [Pose2D(5.0 + 0.5 * k * math.cos(1.0), -2.0 + 0.5 * k * math.sin(1.0), 1.0) for k in range(201)]
    odo = synthetic_odometry(poses, [1000 * k for k in range(201)], seed=3)
    assert (odo[0].x, odo[0].y, odo[0].theta) == (0.0, 0.0, 0.0) and odo[-1].stamp_ms == 200_000
    steps = [math.hypot(b.x - a.x, b.y - a.y) for a, b in itertools.pairwise(odo)]
    assert sum(steps) == pytest.approx(102.0, rel=0.01)
    assert math.degrees(odo[-1].theta) == pytest.approx(50.0, abs=8.0)
    # The same seed gives the same odometry; another seed other noise.
    again = synthetic_odometry(poses, [1000 * k for k in range(201)], seed=3)
    assert again == odo and synthetic_odometry(poses, [0] * 201, seed=4)[-1].x != odo[-1].x


def test_regular_clock() -> None:
    assert regular_clock([5, 10, 15]) == ([5, 10, 15], "logged")
    # A stamp behind the previous one is moved halfway to the next (intel has four), and
    # only that one: the stamps after it stay as logged.
    logged = [0, 100, 200, 150, *range(300, 2300, 100)]
    stamps, how = regular_clock(logged)
    assert stamps[:5] == [0, 100, 200, 250, 300] and stamps[4:] == logged[4:]
    assert how == "logged, 1 repaired"
    assert regular_clock([0, 100, 100, *range(200, 2200, 100)])[0][:4] == [0, 100, 150, 200]
    # No clock at all (every stamp equal, or 0): kept, and said so.
    assert regular_clock([7] * 5) == ([7] * 5, "none")


def test_calibration_figures() -> None:
    """The quality/covariance calibration of the benchmark on hand-made poses: AUC over every
    right/wrong pair (ties half), the bands, and the 95 % ellipse check."""
    cov = np.diag([0.01, 0.01])
    samples = [
        PoseSample(0.9, np.array([0.1, 0.0]), cov),  # right, Mahalanobis² 1: inside
        PoseSample(0.8, np.array([0.0, 0.05]), None),  # right, no covariance: not counted
        PoseSample(0.1, np.array([0.5, 0.0]), cov),  # wrong, Mahalanobis² 25: outside
        PoseSample(0.8, np.array([0.0, -0.4]), cov),  # wrong, 16: outside
    ]
    cal = calibrate(samples, 0.3)
    assert (cal.n, cal.n_wrong) == (4, 2)
    assert cal.auc == pytest.approx(3.5 / 4)  # 0.9 beats both, 0.8 beats 0.1 and ties 0.8
    assert cal.inside_95_pct == pytest.approx(100.0 / 3)
    assert [b.n for b in cal.bands] == [1, 0, 0, 0, 3]  # 0.8 and 0.9 fall in [0.8, 1.0]
    assert cal.bands[0].wrong_pct == 100.0 and cal.bands[4].wrong_pct == pytest.approx(100.0 / 3)
    assert cal.bands[4].median_mm == pytest.approx(100.0)
    assert math.isnan(calibrate(samples[:2], 0.3).auc)  # no wrong pose: nothing to separate
