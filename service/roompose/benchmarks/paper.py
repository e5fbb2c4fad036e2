"""Benchmark of the paper's method end to end: survey → reference room → corners → alignment.

Sections (fixed seeds; wall-clock timings on a shared machine are noisy — CPU seconds are
given beside them):
- survey: build time of the reference room from an exploratory drive (600 frames, 75 s at
  8 Hz) and its RMS against the true walls (and reflector posts) after an SE(2) fit;
- localize: brute force (64³ grid), Monte Carlo (4096 grid samples) and SGD against the
  surveyed room over 100 static poses in the paper's hall: mean |error| in x, y, θ and the
  median / p95 time per frame, beside the paper's figures (0.75 / 0.79 cm; NAV-350 0.88 cm);
- corners: the surveyed classifier's precision / recall on the held-out static frames and the
  error of the refined room corners.

``quick=True`` shrinks everything (a short drive, a few poses, a 32³ grid) to a few seconds.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from roompose.core import corners as C
from roompose.core import geom
from roompose.core.align import paper as A
from roompose.core.filters import filter_points, room_stats
from roompose.core.paper_localizer import PaperLocalizer
from roompose.core.room import Room
from roompose.core.scanpoints import scan_to_points
from roompose.core.survey import survey
from roompose.core.types import FloatArray

if TYPE_CHECKING:
    from roompose.core.survey import SurveyResult
    from roompose.sim import SimFrame

SEED = 20261213
PAPER = {"mean_error_cm": [0.75, 0.79], "nav350_cm": 0.88}


def _pct(a: list[float], q: float) -> float:
    return float(np.percentile(a, q)) if a else math.nan


def _truth_field(room: Room) -> tuple[A.ReferenceField, FloatArray]:
    wp, wn = A.sample_segments(room.segments(), 0.005)
    ang = np.linspace(0.0, 2.0 * math.pi, 64, endpoint=False)
    d = np.column_stack([np.cos(ang), np.sin(ang)])
    parts_p, parts_n = [wp], [wn]
    for lm in room.reflectors():
        parts_p.append(np.array([lm.x, lm.y]) + 0.04 * d)
        parts_n.append(d)
    tp = np.vstack(parts_p)
    return A.build_field(tp, np.vstack(parts_n), res=0.01), tp


def reference_rms(points: FloatArray, room: Room) -> tuple[float, FloatArray]:
    """RMS distance (m) of reference points to the true walls and posts after an SE(2) fit."""
    from scipy.spatial import cKDTree

    field, tp = _truth_field(room)
    pose, _, _ = A.gauss_newton(field, points, np.zeros(3), iters=20, caps=(0.3, 0.1, 0.05))
    d, _ = cKDTree(tp).query(geom.transform_points(pose, points))
    return float(np.sqrt(np.mean(d * d))), pose


def run(quick: bool = False) -> dict[str, Any]:
    from roompose.sim import StaticTrajectory, builtin_room, random_static_poses, simulate_frames

    room = builtin_room("paper")
    n_poses = 3 if quick else 100
    out: dict[str, Any] = {"quick": quick, "paper": PAPER, "seed": SEED}
    out["survey"], res = _survey_section(room, 80 if quick else 600)
    poses = random_static_poses(room, n_poses, 1.0, seed=SEED)
    frames = simulate_frames(room, StaticTrajectory(poses, 1), n_poses, seed=SEED + 1)
    out["localize"] = _localize_section(res.room, frames, quick)
    out["corners"] = _corners_section(room, res.room, frames)
    return out


def _survey_section(room: Room, n_survey: int) -> tuple[dict[str, Any], SurveyResult]:
    """Survey a simulated drive of ``n_survey`` frames; its figures and the result."""
    from roompose.sim import DriveTrajectory, simulate_frames

    traj = DriveTrajectory.through_room(room, speed=1.0, yaw_rate=0.8,
                                        duration=n_survey * 0.125 + 1.0, seed=SEED % 1000)
    drive = simulate_frames(room, traj, n_survey, seed=SEED)
    t0, c0 = time.perf_counter(), time.process_time()
    res = survey([f.scan for f in drive], "paper-survey")
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    pts = res.room.points if res.room.points is not None else np.zeros((0, 3))
    rms, fit = reference_rms(pts[:, :2], room)
    return {
        "frames": n_survey, "build_s": wall, "build_cpu_s": cpu, "points": len(pts),
        "rms_vs_truth_cm": 100 * rms, "frame_offset_cm": 100 * math.hypot(fit[0], fit[1]),
        "frame_offset_deg": math.degrees(abs(float(fit[2]))), "marker_found": res.marker_found,
        "corners": len(res.corners), "median_sigma_mm": 1000 * float(np.median(pts[:, 2])),
        "walls": len(res.room.polygons),
    }, res


def _localize_section(surveyed: Room, frames: list[SimFrame], quick: bool) -> dict[str, dict[str, Any]]:
    """Each of the paper's three methods against the surveyed room on the static frames."""
    methods: dict[str, dict[str, Any]] = {}
    bf_opts: dict[str, Any] = {}
    if quick:
        bf_opts = {"steps": (32, 32, 32), "span": (0.08, 0.08, math.radians(1.6))}
    for method, opts in (("bruteforce", bf_opts), ("montecarlo", {}), ("sgd", {})):
        methods[method] = _localize_static(PaperLocalizer(surveyed, method, **opts), frames)
        methods[method]["grid"] = list(opts.get("steps", A.DEFAULT_STEPS)) if method != "sgd" else None
    return methods


def _localize_static(loc: PaperLocalizer, frames: list[SimFrame]) -> dict[str, Any]:
    """Localize every frame from scratch: mean |error| per axis, time per frame, statuses."""
    errs: list[FloatArray] = []
    times: list[float] = []
    statuses: dict[str, int] = {}
    for f in frames:
        loc.reset()
        t = time.perf_counter()
        est = loc.update(f.scan)
        times.append(time.perf_counter() - t)
        statuses[est.status] = statuses.get(est.status, 0) + 1
        if est.pose is not None:
            d = est.pose.as_array() - f.truth_start.as_array()
            d[2] = math.remainder(float(d[2]), 2 * math.pi)
            errs.append(np.abs(d))
    e = np.array(errs) if errs else np.full((1, 3), math.nan)
    return {
        "mean_err_x_cm": 100 * float(e[:, 0].mean()), "mean_err_y_cm": 100 * float(e[:, 1].mean()),
        "mean_err_theta_deg": math.degrees(float(e[:, 2].mean())),
        "mean_err_pos_cm": 100 * float(np.hypot(e[:, 0], e[:, 1]).mean()),
        "median_ms": 1000 * _pct(times, 50), "p95_ms": 1000 * _pct(times, 95),
        "frames": len(frames), "statuses": statuses,
    }


def _corners_section(room: Room, surveyed: Room, frames: list[SimFrame]) -> dict[str, Any]:
    """The surveyed classifier's precision / recall against the true room corners (within 5 cm)
    on the held-out static frames, and the refined corners' error."""
    model = C.CornerClassifier.from_arrays(surveyed.corner_model) if surveyed.corner_model else None
    verts = room.outer if room.outer is not None else np.zeros((0, 2))
    stats = room_stats(surveyed)
    tp = fp = fn = 0
    cerr: list[float] = []
    for f in frames:
        sp = scan_to_points(f.scan)
        fl = filter_points(sp, stats, circular=True)
        c = C.detect(sp.xy[fl.corner_mask])
        if c.n == 0:
            continue
        pos = np.where(np.isnan(c.refined), c.peak, c.refined)
        w = geom.transform_points(f.truth_start.as_array(), pos)
        d = np.hypot(w[:, None, 0] - verts[None, :, 0], w[:, None, 1] - verts[None, :, 1])
        truth = d.min(axis=1) < 0.05
        pred = C.classify(c, model) != C.NONE
        tp += int((pred & truth).sum())
        fp += int((pred & ~truth).sum())
        fn += int((~pred & truth).sum())
        cerr += [float(v) for v in d.min(axis=1)[pred & truth]]
    return {
        "precision": tp / max(tp + fp, 1), "recall": tp / max(tp + fn, 1),
        "true_pos": tp, "false_pos": fp, "false_neg": fn,
        "refined_err_mean_cm": 100 * float(np.mean(cerr)) if cerr else math.nan,
        "refined_err_p95_cm": 100 * _pct(cerr, 95),
        "classifier": "mlp" if model is not None else "rule",
    }


def table(result: dict[str, Any]) -> str:
    s = result["survey"]
    lines = [
        f"paper method (quick={result['quick']})",
        f"survey: {s['frames']} frames in {s['build_s']:.2f} s wall / {s['build_cpu_s']:.2f} s CPU, "
        f"{s['points']} points, RMS vs truth {s['rms_vs_truth_cm']:.2f} cm, frame offset "
        f"{s['frame_offset_cm']:.2f} cm / {s['frame_offset_deg']:.3f}°, marker "
        f"{'found' if s['marker_found'] else 'NOT found'}, {s['corners']} corners",
        "",
        f"{'method':<11} {'x cm':>6} {'y cm':>6} {'θ deg':>7} {'pos cm':>7} {'med ms':>8} {'p95 ms':>8}  statuses",
    ]
    for m, r in result["localize"].items():
        lines.append(
            f"{m:<11} {r['mean_err_x_cm']:6.3f} {r['mean_err_y_cm']:6.3f} {r['mean_err_theta_deg']:7.4f} "
            f"{r['mean_err_pos_cm']:7.3f} {r['median_ms']:8.1f} {r['p95_ms']:8.1f}  {r['statuses']}"
        )
    p = result["paper"]
    lines.append(f"{'paper':<11} mean error {p['mean_error_cm'][0]} / {p['mean_error_cm'][1]} cm; "
                 f"NAV-350 {p['nav350_cm']} cm")
    c = result["corners"]
    lines += [
        "",
        f"corners ({c['classifier']}): precision {c['precision']:.3f}, recall {c['recall']:.3f} "
        f"(tp {c['true_pos']}, fp {c['false_pos']}, fn {c['false_neg']}); refined corner error "
        f"mean {c['refined_err_mean_cm']:.2f} cm, p95 {c['refined_err_p95_cm']:.2f} cm",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    import sys

    print(table(run(quick="--quick" in sys.argv)))
