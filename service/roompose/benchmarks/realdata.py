"""Real-data benchmark (issue 11): the CARMEN logs in ``shared/data/carmen``, with and without odometry.

Protocol per log (docs/realdata.md):

- map: ``core.mapping.map_from_poses`` from the EVEN scans at their logged poses;
- the ODD scans localized in sequence by ``make_localizer(room, "default")``, seeded once with
  ``set_initial_pose`` at the first odd scan's logged pose (5 cm, 2°);
- twice: without odometry, and with synthetic wheel odometry built from the logged poses
  (:func:`synthetic_odometry`: 2 % scale error, 0.5°/m heading bias, white noise 1 cm + 2 % of
  each step and 0.3° + 3 % of each turn, in the odometry's own frame from (0, 0, 0), fixed
  seed). The corrected logs' own odom fields and ODOM lines hold corrected poses: never used;
- the peer, in the same run: small-gicp point-to-point ICP of each odd scan against the map's
  points, seeded by its previous pose composed with the same odometry increment (or with no
  increment in the run without odometry).
- a second peer where the GPL ``amcl`` bindings are installed (never a dependency): Nav2's AMCL
  over the run with odometry, from the same first pose (``amcl_peer``).

``--swapped`` (``run(swapped=True)``) exchanges the halves: the map from the odd scans, the
even ones localized. It is another map of the same places, so the look-alikes and the
corridor minima a map happens to have fall elsewhere: a check that no decision was fitted to
one map.

Several corrected logs carry no clock (every FLASER stamp equal, or 0): their stamps are kept
as they are, and the localizer, seeing stamps that do not advance, searches the reach of the
last pose instead of predicting (:func:`regular_clock`); the table says which logs.

Figures per log and run: scans, share reported ``tracking``, median / p95 position error and
median heading error over every scan that has a pose, share reported ``tracking`` while more
than 0.3 m off, share ``coasting``, median / p99 ms per ``update`` call; the peer's median /
p95 and ms.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

import roompose
from roompose.benchmarks import amcl_peer
from roompose.benchmarks.calibration import PoseSample, calibrate
from roompose.core.align import block_scores
from roompose.core.geom import between, compose
from roompose.core.mapping import map_from_poses
from roompose.core.methods import make_localizer
from roompose.core.prefilter import prefilter
from roompose.core.room import Room
from roompose.core.types import FloatArray, Pose2D, PoseEstimate, Scan
from roompose.runtime.carmen import FlaserRecord, OdomSample, read_carmen_records

SEED = 20261214
#: Synthetic odometry: scale error, heading bias per metre, white noise per step.
ODOM_SCALE = 0.02
ODOM_BIAS_RAD_PER_M = math.radians(0.5)
ODOM_SIGMA_XY = 0.01
ODOM_SIGMA_XY_PER_M = 0.02
ODOM_SIGMA_TH = math.radians(0.3)
ODOM_SIGMA_TH_PER_RAD = 0.03
#: "Tracking while wrong": reported ``tracking`` but further than this from the logged pose.
WRONG_M = 0.3
#: Synthetic clock for logs without one (ms per logged scan): about the typical period of the
#: logs that have a clock (edmonton 2.1 s, intel 2.9 s, freiburg-101 3.2 s, fhw 4.1 s, seattle 4.9 s).
QUICK_SCANS = 120  # FLASER lines read per log with --quick
INITIAL_SIGMA_XY = 0.05
INITIAL_SIGMA_THETA = math.radians(2.0)
#: Scans of the AMCL peer's wiring check (``_amcl_row``).
AMCL_CHECK_SCANS = 30


def shared_dir() -> Path:
    """``../shared`` beside the repository (as tests/conftest.py finds it)."""
    return Path(roompose.__file__).resolve().parents[2].parent / "shared"


def carmen_logs(shared: Path | None = None) -> list[Path]:
    return sorted(((shared or shared_dir()) / "data" / "carmen").glob("*.log.gz"))


def log_name(path: Path) -> str:
    return path.name.split(".")[0].removesuffix("-corrected")


# ------------------------------------------------------------------------------ inputs
@dataclass
class LogData:
    name: str
    records: list[FlaserRecord]
    clock: str  # "logged" or "synthetic"

    @property
    def scans(self) -> list[Scan]:
        return [r.scan for r in self.records]

    @property
    def poses(self) -> list[Pose2D]:
        return [r.pose for r in self.records]


def regular_clock(stamps_ms: Sequence[int]) -> tuple[list[int], str]:
    """The scans' stamps as the protocol uses them, and which clock that is.

    A log whose stamps mostly go forward keeps them; the few that do not (intel has four
    stamps up to 0.9 s behind the previous one) are moved halfway to the next stamp. A log
    without a usable clock (every stamp equal, or 0: belgioioso, csail, orebro) keeps its
    stamps: inventing a period would hand the localizer a speed the log does not have.
    """
    s = np.asarray(stamps_ms, dtype=np.int64)
    if s.size < 2:
        return [int(v) for v in s], "logged"
    steps = np.diff(s)
    forward = steps > 0
    if forward.mean() < 0.95:
        return [int(v) for v in s], "none"
    if forward.all():
        return [int(v) for v in s], "logged"
    med = int(np.median(steps[forward]))
    out = s.tolist()
    for k in range(1, len(out)):
        if out[k] > out[k - 1]:
            continue
        # Halfway to the next logged stamp past the previous one, so the repair does not push
        # the stamps after it (moving it a whole step on would cascade down the log).
        nxt = next((v for v in out[k + 1 :] if v > out[k - 1] + 1), None)
        out[k] = (out[k - 1] + nxt) // 2 if nxt is not None else out[k - 1] + med
    return out, f"logged, {int((~forward).sum())} repaired"


def load_log(path: Path, max_scans: int | None = None) -> LogData:
    """The log's FLASER records on the protocol's clock (:func:`regular_clock`)."""
    recs = list(read_carmen_records(path, max_scans=max_scans))
    stamps, clock = regular_clock([r.scan.stamp_ms for r in recs])
    if clock != "logged":
        recs = [
            replace(r, scan=replace(r.scan, stamp_ms=t), odom=replace(r.odom, stamp_ms=t))
            for r, t in zip(recs, stamps, strict=True)
        ]
    return LogData(log_name(path), recs, clock)


def synthetic_odometry(poses: Sequence[Pose2D], stamps_ms: Sequence[int], seed: int = SEED) -> list[OdomSample]:
    """Wheel odometry from a pose sequence: one cumulative sample per pose, from (0, 0, 0).

    Each step's true increment (in the vehicle frame) is scaled by 1 + 2 %, turned by a heading
    bias of 0.5° per metre driven, and gets white noise of 1 cm + 2 % of the step on x and y and
    0.3° + 3 % of the turn on theta; the samples integrate those increments.
    """
    rng = np.random.default_rng(seed)
    out = [OdomSample(int(stamps_ms[0]), 0.0, 0.0, 0.0, source="synthetic")]
    o = np.zeros(3)
    for k in range(1, len(poses)):
        d = between(poses[k - 1].as_array(), poses[k].as_array())
        step = math.hypot(float(d[0]), float(d[1]))
        turn = abs(float(d[2]))
        sxy = ODOM_SIGMA_XY + ODOM_SIGMA_XY_PER_M * step
        sth = ODOM_SIGMA_TH + ODOM_SIGMA_TH_PER_RAD * turn
        nx, ny, nth = rng.standard_normal(3)
        inc = np.array([
            (1.0 + ODOM_SCALE) * d[0] + sxy * nx,
            (1.0 + ODOM_SCALE) * d[1] + sxy * ny,
            d[2] + ODOM_BIAS_RAD_PER_M * step + sth * nth,
        ])
        o = compose(o, inc)
        out.append(OdomSample(int(stamps_ms[k]), float(o[0]), float(o[1]), float(o[2]), source="synthetic"))
    return out


# ------------------------------------------------------------------------------ odometry port
def odom_argument(sample: OdomSample) -> Pose2D:
    """What ``update(scan, odom=...)`` takes: the cumulative odometry pose at the scan's stamp."""
    return sample.pose()


# ------------------------------------------------------------------------------ the peer
class IcpPeer:
    """small-gicp point-to-point ICP of a scan against the map's points (2-D points at z = 0)."""

    def __init__(self, room: Room, max_correspondence: float = 0.5, max_iterations: int = 50) -> None:
        import small_gicp

        assert room.points is not None
        P = np.column_stack([room.points[:, :2], np.zeros(len(room.points))])
        self._sg = small_gicp
        self.target = small_gicp.PointCloud(P)
        self.tree = small_gicp.KdTree(self.target)
        self.max_corr = max_correspondence
        self.max_iter = max_iterations

    def align(self, scan: Scan, init: FloatArray) -> tuple[FloatArray, bool]:
        fp = prefilter(scan)
        src = self._sg.PointCloud(np.column_stack([fp.xy, np.zeros(len(fp.xy))]))
        c, s = math.cos(float(init[2])), math.sin(float(init[2]))
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:2, 3] = init[:2]
        res = self._sg.align(self.target, src, self.tree, init_T_target_source=T,
                             registration_type="ICP", max_correspondence_distance=self.max_corr,
                             max_iterations=self.max_iter, num_threads=1)
        M = np.asarray(res.T_target_source)
        return np.array([M[0, 3], M[1, 3], math.atan2(M[1, 0], M[0, 0])]), bool(res.converged)


# ------------------------------------------------------------------------------ one run
def _pct(a: Sequence[float] | FloatArray, q: float) -> float:
    return float(np.percentile(np.asarray(a, dtype=np.float64), q)) if len(a) else math.nan


def _errors(est: FloatArray, truth: FloatArray) -> tuple[float, float]:
    return (math.hypot(float(est[0] - truth[0]), float(est[1] - truth[1])),
            abs(math.remainder(float(est[2] - truth[2]), 2 * math.pi)))


def _summary(
    n: int, pos: list[float], head: list[float], ms: list[float], cpu_ms: list[float]
) -> dict[str, Any]:
    """Error and time figures; ``ms`` is wall time, ``cpu_ms`` this thread's CPU time, which
    other work on the machine does not inflate (runs on a shared machine compare by it)."""
    return {
        "scans_with_pose": len(pos),
        "median_mm": 1000.0 * _pct(pos, 50),
        "p95_mm": 1000.0 * _pct(pos, 95),
        "max_mm": 1000.0 * (max(pos) if pos else math.nan),
        "heading_median_deg": math.degrees(_pct(head, 50)),
        "heading_p95_deg": math.degrees(_pct(head, 95)),
        "ms_median": _pct(ms, 50),
        "ms_p99": _pct(ms, 99),
        "cpu_ms_median": _pct(cpu_ms, 50),
        "cpu_ms_p99": _pct(cpu_ms, 99),
    }


def localize_sequence(
    room: Room,
    scans: Sequence[Scan],
    truth: Sequence[Pose2D],
    odom: Sequence[OdomSample] | None,
    *,
    peer: IcpPeer | None = None,
    on_estimate: Callable[[int, PoseEstimate], None] | None = None,
    samples: list[PoseSample] | None = None,
) -> dict[str, Any]:
    """Localize ``scans`` in sequence (the protocol's odd scans) and score them against ``truth``;
    every pose reported is also appended to ``samples`` (for a calibration over several logs)."""
    loc = make_localizer(room, "default")
    t0p = truth[0]
    loc.set_initial_pose(t0p.x, t0p.y, t0p.theta, INITIAL_SIGMA_XY, INITIAL_SIGMA_THETA)
    use_odom = odom is not None
    n = len(scans)
    pos: list[float] = []
    head: list[float] = []
    ms: list[float] = []
    cpu_ms: list[float] = []
    statuses: dict[str, int] = {}
    tracking = wrong = coasting = 0
    mine: list[PoseSample] = []
    for k, (scan, tp) in enumerate(zip(scans, truth, strict=True)):
        t0, c0 = time.perf_counter(), time.thread_time()
        est = loc.update(scan, odom=None if odom is None else odom_argument(odom[k]))
        ms.append(1000.0 * (time.perf_counter() - t0))
        cpu_ms.append(1000.0 * (time.thread_time() - c0))
        statuses[est.status] = statuses.get(est.status, 0) + 1
        if on_estimate is not None:
            on_estimate(k, est)
        if est.status == "tracking":
            tracking += 1
        elif str(est.status) == "coasting":
            coasting += 1
        if est.pose is None:
            continue
        e, h = _errors(est.pose.as_array(), tp.as_array())
        pos.append(e)
        head.append(h)
        mine.append(PoseSample(est.quality, np.array([est.pose.x - tp.x, est.pose.y - tp.y]),
                               None if est.covariance is None else est.covariance[:2, :2]))
        if est.status == "tracking" and e > WRONG_M:
            wrong += 1
    out = {
        "scans": n,
        "odometry_used": use_odom,
        "tracking_pct": 100.0 * tracking / max(n, 1),
        "tracking_wrong_pct": 100.0 * wrong / max(n, 1),
        "coasting_pct": 100.0 * coasting / max(n, 1),
        "statuses": statuses,
        **_summary(n, pos, head, ms, cpu_ms),
        "calibration": calibrate(mine, WRONG_M).as_dict(),
    }
    if samples is not None:
        samples.extend(mine)
    if peer is not None:
        out["peer"] = run_peer(peer, scans, truth, odom)
    return out


def run_peer(
    peer: IcpPeer, scans: Sequence[Scan], truth: Sequence[Pose2D], odom: Sequence[OdomSample] | None
) -> dict[str, Any]:
    """The peer over the same scans: previous ICP pose ⊕ odometry increment (identity without)."""
    pose = truth[0].as_array()
    pos: list[float] = []
    head: list[float] = []
    ms: list[float] = []
    cpu_ms: list[float] = []
    for k, (scan, tp) in enumerate(zip(scans, truth, strict=True)):
        if k > 0 and odom is not None:
            inc = between(odom[k - 1].pose().as_array(), odom[k].pose().as_array())
            seed = compose(pose, inc)
        else:
            seed = pose
        t0, c0 = time.perf_counter(), time.thread_time()
        pose, _ = peer.align(scan, seed)
        ms.append(1000.0 * (time.perf_counter() - t0))
        cpu_ms.append(1000.0 * (time.thread_time() - c0))
        e, h = _errors(pose, tp.as_array())
        pos.append(e)
        head.append(h)
    return _peer_summary(pos, head, ms, cpu_ms)


def _peer_summary(pos: list[float], head: list[float], ms: list[float], cpu_ms: list[float]) -> dict[str, Any]:
    """A peer's run scored as ``_summary`` scores roompose's, and its share of scans more than
    ``WRONG_M`` off (a peer has no status, so every pose counts)."""
    off = sum(e > WRONG_M for e in pos)
    return {**_summary(len(pos), pos, head, ms, cpu_ms), "off_pct": 100.0 * off / max(len(pos), 1)}


def reference_consistency(log: LogData) -> dict[str, Any]:
    """How far the logged poses disagree with each other locally, measured without roompose's
    own fit: each odd scan aligned by the peer's ICP (0.2 m correspondences) to a map of only
    its two neighbouring even scans at their logged poses, from its own logged pose. The
    distance it moves is a floor under any localizer's error against these poses."""
    poses = log.poses
    moved: list[float] = []
    for k in range(1, len(log.scans) - 1, 2):
        est = neighbour_fit(log, k)
        if est is not None:
            moved.append(math.hypot(float(est[0]) - poses[k].x, float(est[1]) - poses[k].y))
    return {"scans": len(moved), "median_mm": 1000.0 * _pct(moved, 50), "p95_mm": 1000.0 * _pct(moved, 95)}


def neighbour_fit(log: LogData, k: int) -> FloatArray | None:
    """Scan ``k``'s pose (3,) by the peer's ICP (0.2 m correspondences) on a map of only scans
    ``k - 1`` and ``k + 1`` at their logged poses, from its own logged pose; None when those two
    give too few points or the ICP does not converge."""
    scans, poses = log.scans, log.poses
    local = map_from_poses([scans[k - 1], scans[k + 1]], [poses[k - 1], poses[k + 1]], "local")
    if local.points is None or len(local.points) < 50:
        return None
    est, ok = IcpPeer(local, max_correspondence=0.2).align(scans[k], poses[k].as_array())
    return est if ok else None


def protocol(
    log: LogData, *, with_peer: bool = True, seed: int = SEED,
    on_estimate: Callable[[str, int, PoseEstimate], None] | None = None,
    samples: dict[str, list[PoseSample]] | None = None,
    swapped: bool = False,
) -> dict[str, Any]:
    """The protocol on one log: map from the even scans, both runs over the odd ones (with
    ``swapped``, map from the odd scans and the runs over the even ones: another map of the
    same places, whose look-alikes and corridor minima fall elsewhere); each run's poses are
    appended to ``samples[run]`` if given."""
    scans, poses = log.scans, log.poses
    mapped, localized = (1, 0) if swapped else (0, 1)
    t0 = time.perf_counter()
    room = map_from_poses(scans[mapped::2], poses[mapped::2], log.name)
    map_s = time.perf_counter() - t0
    run_scans, run_truth = scans[localized::2], poses[localized::2]
    # Odometry runs at the logged scans' rate (every scan, both halves), so the increment
    # between two localized scans integrates two noisy steps.
    odo_all = synthetic_odometry(poses, [s.stamp_ms for s in scans], seed=seed)
    odo = odo_all[localized::2]
    peer = None
    if with_peer:
        try:
            peer = IcpPeer(room)
        except ImportError:
            peer = None
    out: dict[str, Any] = {
        "scans_in_log": len(scans),
        "map_points": int(0 if room.points is None else len(room.points)),
        "map_s": map_s,
        "clock": log.clock,
        "beams": scans[0].n if scans else 0,
        "angle_step_deg": math.degrees(scans[0].angle_step) if scans else math.nan,
    }

    def hook(run: str) -> Callable[[int, PoseEstimate], None] | None:
        if on_estimate is None:
            return None
        return lambda k, est: on_estimate(run, k, est)

    out["no_odometry"] = localize_sequence(room, run_scans, run_truth, None, peer=peer,
                                           on_estimate=hook("no_odometry"),
                                           samples=None if samples is None else samples["no_odometry"])
    out["odometry"] = localize_sequence(room, run_scans, run_truth, odo, peer=peer,
                                        on_estimate=hook("odometry"),
                                        samples=None if samples is None else samples["odometry"])
    if peer is None:
        out["peer"] = {"skipped": "small_gicp is not installed (pip install roompose[bench])"}
    else:
        out["reference"] = reference_consistency(log)
    if with_peer:
        out["odometry"]["amcl"] = _amcl_row(room, run_scans, run_truth, odo)
    return out


def _amcl_row(room: Room, scans: Sequence[Scan], truth: Sequence[Pose2D],
              odom: Sequence[OdomSample]) -> dict[str, Any]:
    """Nav2's AMCL over the run with odometry (it has no mode without), and its wiring check:
    the run's first ``AMCL_CHECK_SCANS`` scans as wired (the grid's origin a cell's centre, as
    the bindings' source says) against the same scans with the map's centre passed as the
    origin (Nav2's internal convention, which the bindings convert from). Wired right, the
    first follows the logged poses and the second does not. Skipped unless the GPL bindings
    are installed."""
    if not amcl_peer.available():
        return {"skipped": "the amcl bindings are not installed (GPL: pip install amcl yourself)"}
    k = AMCL_CHECK_SCANS
    row, pos = run_amcl(amcl_peer.AmclPeer(room), scans, truth, odom)
    wrong, _ = run_amcl(amcl_peer.AmclPeer(room, origin_as_centre=True), scans[:k], truth[:k], odom[:k])
    row["wiring"] = {"scans": k, "median_mm": 1000.0 * _pct(pos[:k], 50),
                     "origin_as_centre_median_mm": wrong["median_mm"]}
    return row


def run_amcl(peer: amcl_peer.AmclPeer, scans: Sequence[Scan], truth: Sequence[Pose2D],
             odom: Sequence[OdomSample]) -> tuple[dict[str, Any], list[float]]:
    """AMCL over the scans in sequence from the first logged pose (the protocol's σ), fed the
    cumulative odometry pose at each scan, scored as ``run_peer`` scores the ICP peer; and
    each scan's position error (m)."""
    peer.start(truth[0], INITIAL_SIGMA_XY, INITIAL_SIGMA_THETA)
    pos: list[float] = []
    head: list[float] = []
    ms: list[float] = []
    cpu_ms: list[float] = []
    for scan, tp, o in zip(scans, truth, odom, strict=True):
        t0, c0 = time.perf_counter(), time.thread_time()
        est = peer.update(scan, odom_argument(o))
        ms.append(1000.0 * (time.perf_counter() - t0))
        cpu_ms.append(1000.0 * (time.thread_time() - c0))
        e, h = _errors(est, tp.as_array())
        pos.append(e)
        head.append(h)
    return _peer_summary(pos, head, ms, cpu_ms), pos


# ------------------------------------------------------------------------------ entry points
def run(quick: bool = False, shared: Path | None = None, swapped: bool = False) -> dict[str, Any]:
    logs = carmen_logs(shared)
    if not logs:
        return {"skipped": f"no CARMEN logs under {(shared or shared_dir()) / 'data' / 'carmen'}"}
    res: dict[str, Any] = {"quick_scans": QUICK_SCANS if quick else None, "swapped": swapped, "logs": {}}
    # The search kernel's import and cached machine code (0.5-0.8 s) are the process's
    # start-up, which the service's workers pay when they start (``workers.w_init``): left
    # to the first search, they went into one scan of the first log (belgioioso's second
    # without odometry: 497-804 ms of CPU, the slowest scan of the whole bench).
    t0 = time.perf_counter()
    block_scores.warm_up()
    res["kernel_warm_up_s"] = round(time.perf_counter() - t0, 3)
    samples: dict[str, list[PoseSample]] = {"no_odometry": [], "odometry": []}
    for path in logs:
        log = load_log(path, QUICK_SCANS if quick else None)
        res["logs"][log.name] = protocol(log, samples=samples, swapped=swapped)
    res["calibration"] = {run: calibrate(got, WRONG_M).as_dict() for run, got in samples.items()}
    return res


def _f(v: Any, nd: int = 1) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.{nd}f}"
    return str(v)


def table(result: dict[str, Any]) -> str:
    if "skipped" in result:
        return f"realdata: skipped ({result['skipped']})"
    hdr = (f"{'log':13} {'run':7} {'scans':>5} {'track%':>6} {'med mm':>7} {'p95 mm':>7} "
           f"{'head°':>5} {'wrong%':>6} {'coast%':>6} {'ms med':>6} {'ms p99':>6} "
           f"{'cpu med':>7} {'cpu p99':>7} | {'peer med':>8} {'p95':>6} {'ms':>5} | {'amcl med':>8} {'p95':>6} "
           f"{'off%':>5}")
    halves = ("odd", "even") if result.get("swapped") else ("even", "odd")
    lines = [
        f"map: {halves[0]} scans at their logged poses; {halves[1]} scans localized in sequence; wrong% = reported "
        "tracking while > 0.3 m off; ms = wall, cpu = this thread's CPU ms per scan (what a "
        "busy machine does not inflate); peer = small-gicp point-to-point ICP, same seeds",
        hdr,
        "-" * len(hdr),
    ]
    for name, r in result.get("logs", {}).items():
        for key, label in (("no_odometry", "no odo"), ("odometry", "odo")):
            c = r[key]
            p = c.get("peer", {})
            am = c.get("amcl", {})
            lines.append(
                f"{name:13} {label:7} {c['scans']:>5} {_f(c['tracking_pct']):>6} {_f(c['median_mm']):>7} "
                f"{_f(c['p95_mm']):>7} {_f(c['heading_median_deg'], 2):>5} {_f(c['tracking_wrong_pct']):>6} "
                f"{_f(c['coasting_pct']):>6} {_f(c['ms_median']):>6} {_f(c['ms_p99']):>6} "
                f"{_f(c['cpu_ms_median']):>7} {_f(c['cpu_ms_p99']):>7} | "
                f"{_f(p.get('median_mm', math.nan)):>8} {_f(p.get('p95_mm', math.nan)):>6} "
                f"{_f(p.get('ms_median', math.nan), 2):>5} | "
                f"{_f(am.get('median_mm', math.nan)):>8} {_f(am.get('p95_mm', math.nan)):>6} "
                f"{_f(am.get('off_pct', math.nan)):>5}"
            )
    wiring = [f"{n} {_f(r['odometry']['amcl']['wiring']['median_mm'], 0)} / "
              f"{_f(r['odometry']['amcl']['wiring']['origin_as_centre_median_mm'], 0)}"
              for n, r in result.get("logs", {}).items() if "wiring" in r["odometry"].get("amcl", {})]
    skipped = {r["odometry"]["amcl"]["skipped"] for r in result.get("logs", {}).values()
               if "skipped" in r["odometry"].get("amcl", {})}
    if skipped:
        lines.append("amcl: skipped (" + "; ".join(sorted(skipped)) + ")")
    if wiring:
        lines.append(f"amcl = Nav2's AMCL (PyPI bindings, beam model, roompose's odometry α, amcl_peer.BEAM_MODEL); "
                     f"its wiring check, median mm over the first {AMCL_CHECK_SCANS} scans as wired / with "
                     "the grid origin taken as the map's centre: " + ", ".join(wiring))
    refs = [f"{n} {_f(r['reference']['median_mm'])} / {_f(r['reference']['p95_mm'])}"
            for n, r in result.get("logs", {}).items() if "reference" in r]
    if refs:
        lines.append("logged poses' local consistency (each odd scan ICP-aligned to its two even "
                     "neighbours at their logged poses; median / p95 mm moved): " + ", ".join(refs))
    for run, cal in result.get("calibration", {}).items():
        bands = ", ".join(
            f"[{b['lo']:.1f}, {b['hi']:.1f}{']' if b['hi'] >= 1.0 else ')'}: {b['n']} poses "
            f"{_f(b['wrong_pct'])} % wrong" for b in cal["bands"])
        lines.append(
            f"quality vs error, {run.replace('_', ' ')}, every log: {cal['n']} poses, "
            f"{cal['n_wrong']} > {WRONG_M} m off; AUC {_f(cal['auc'], 3)}; error inside the 95 % "
            f"ellipse {_f(cal['inside_95_pct'])} %; {bands}")
    clocks = [f"{n} ({r['clock']})" for n, r in result.get("logs", {}).items() if r.get("clock") != "logged"]
    if clocks:
        lines.append("clock: none = the log's stamps do not advance (kept as they are); "
                     "repaired = stamps that went back moved halfway to the next: " + ", ".join(clocks))
    return "\n".join(lines)


__all__ = ["load_log", "localize_sequence", "neighbour_fit", "protocol", "run", "synthetic_odometry", "table"]
