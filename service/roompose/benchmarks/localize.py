"""Benchmarks of the default localizer (issue 5 targets), side by side with its peers.

Sections (fixed seeds; timings are wall-clock per call on one core and noisy on a shared box):
- static: the paper's hall, 12 mm noise, beam footprint, poses ≥ 1 m from walls, several
  frames per pose; errors vs the drawn room and RMS / Cramér–Rao bound; also vs a room surveyed
  by roompose itself (``core.survey``) after an SE(2) fit of the estimated to the true poses.
- driving: 1.5 m/s, 60°/s turns, 4 people; pose at the scan's stamp (de-skew).
- speed: tracking update time, the bare fit, small-gicp point-to-plane ICP on the same frames
  and initial guesses, and the paper's brute force on a few frames.
- relocalization: success and time from random poses without a prior; symmetric rectangle.
- scale: the 150 m x 80 m warehouse — load time, memory, hinted / unhinted relocalization.
- carmen: real logs, map from every other scan at its logged pose, the rest localized in
  sequence from the first pose only.
- service drive: the service bench's own drive as its tracking worker receives it (encoded,
  framed, shipped as a pickled ``Localize`` of the answer's payload), replayed into a worker
  process set up as the pool sets one up; the thread CPU per frame of unpickling, handling
  (decode and update) and pickling the reply, and of the decode alone.
"""

from __future__ import annotations

import dataclasses
import math
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np

import roompose
from roompose.core.align import gn
from roompose.core.geom import fit_se2
from roompose.core.localizer import Localizer
from roompose.core.prefilter import prefilter
from roompose.core.room import Room
from roompose.core.types import FloatArray

SEED = 20261213


def _shared_dir() -> Path:
    return Path(roompose.__file__).resolve().parents[2].parent / "shared"


def _pct(a: list[float] | FloatArray, q: float) -> float:
    return float(np.percentile(np.asarray(a, dtype=np.float64), q)) if len(a) else math.nan


def _err(est: FloatArray, truth: FloatArray) -> FloatArray:
    d = est - truth
    d[2] = math.remainder(float(d[2]), 2 * math.pi)
    return d


# -------------------------------------------------------------------------------- static
def _static(quick: bool) -> dict[str, Any]:
    from roompose.sim import StaticTrajectory, builtin_room, random_static_poses, simulate_frames

    room = builtin_room("paper")
    n_poses, per = (4, 3) if quick else (100, 3)
    poses = random_static_poses(room, n_poses, clearance=1.0, seed=SEED)
    frames = simulate_frames(room, StaticTrajectory(poses, frames_per_pose=per), seed=SEED)
    out: dict[str, Any] = {"poses": n_poses, "frames_per_pose": per}
    loc = Localizer(room)
    errs: list[FloatArray] = []
    crl: list[FloatArray] = []
    ts: list[float] = []
    first_ts: list[float] = []  # the frame after the global one: the track's velocity is unknown
    steady_ts: list[float] = []  # the frames after that
    reloc_ts: list[float] = []
    for fr in frames:
        if fr.index % per == 0:
            loc.reset()  # every pose starts without a prior: the first frame is global
        t0 = time.perf_counter()
        est = loc.update(fr.scan)
        dt = 1000.0 * (time.perf_counter() - t0)
        (reloc_ts if fr.index % per == 0 else ts).append(dt)
        if fr.index % per:
            (first_ts if fr.index % per == 1 else steady_ts).append(dt)
        if est.pose is None or est.crlb is None:
            errs.append(np.full(3, np.nan))
            continue
        e = _err(est.pose.as_array(), fr.truth_start.as_array())
        errs.append(e)
        crl.append(np.diag(est.crlb))
    E = np.array(errs)
    pe = np.hypot(E[:, 0], E[:, 1])
    C = np.array(crl)
    out["drawn"] = {
        "mean_pos_mm": 1000 * float(np.nanmean(pe)),
        "rms_pos_mm": 1000 * float(np.sqrt(np.nanmean(pe**2))),
        "mean_heading_deg": float(np.degrees(np.nanmean(np.abs(E[:, 2])))),
        "rms_over_crlb_xyz": [float(v) for v in np.sqrt(np.nanmean(E**2, axis=0) / C.mean(axis=0))],
        "crlb_pos_mm": 1000 * float(np.sqrt(C[:, 0].mean() + C[:, 1].mean())),
        "failed_frames": int(np.isnan(pe).sum()),
        "track_ms_median": _pct(ts, 50),
        "track_ms_p99": _pct(ts, 99),
        # The two kinds of tracked frame, apart: their costs differ fivefold, so the median of
        # both together falls between the two and moves with whichever share is larger.
        "track_first_ms_median": _pct(first_ts, 50),
        "track_steady_ms_median": _pct(steady_ts, 50),
        "reloc_ms_median": _pct(reloc_ts, 50),
    }
    # The survey alone takes seconds; the quick run skips it.
    out["surveyed"] = {"skipped": "quick run"} if quick else _static_surveyed(room, frames, quick)
    out["_frames"] = frames  # reused by the speed section, dropped before JSON
    return out


def _static_surveyed(room: Room, frames: list[Any], quick: bool) -> dict[str, Any]:
    try:
        from roompose.core.survey import survey
    except ImportError:
        return {"skipped": "roompose.core.survey is not available"}
    from roompose.sim import DriveTrajectory, simulate_frames

    n = 160 if quick else 480
    drive = DriveTrajectory.through_room(room, speed=0.8, yaw_rate=0.6, duration=n * 0.125, seed=SEED)
    expl = simulate_frames(room, drive, n, seed=SEED + 1)
    t0 = time.perf_counter()
    res = survey([f.scan for f in expl], "surveyed", train=False)
    build_s = time.perf_counter() - t0
    loc = Localizer(res.room)
    est, truth = [], []
    per = 3
    for fr in frames:
        if fr.index % per == 0:
            loc.reset()
        e = loc.update(fr.scan)
        if e.pose is not None and e.status == "tracking":
            est.append(e.pose.as_array())
            truth.append(fr.truth_start.as_array())
    if len(est) < 3:
        return {"survey_s": build_s, "tracked": len(est), "note": "too few tracked frames"}
    A, B = np.array(est), np.array(truth)
    # The surveyed room has its own (standard) frame: fit it onto the truth frame first.
    tr = fit_se2(A[:, :2], B[:, :2])
    c, s = math.cos(tr[2]), math.sin(tr[2])
    xy = np.column_stack([c * A[:, 0] - s * A[:, 1] + tr[0], s * A[:, 0] + c * A[:, 1] + tr[1]])
    th = A[:, 2] + tr[2]
    pe = np.hypot(xy[:, 0] - B[:, 0], xy[:, 1] - B[:, 1])
    he = np.abs(np.remainder(th - B[:, 2] + math.pi, 2 * math.pi) - math.pi)
    return {
        "survey_frames": n,
        "survey_s": build_s,
        "tracked": len(est),
        "mean_pos_mm": 1000 * float(pe.mean()),
        "mean_heading_deg": float(np.degrees(he.mean())),
    }


# -------------------------------------------------------------------------------- driving
def _driving(quick: bool) -> dict[str, Any]:
    from roompose.sim import DriveTrajectory, builtin_room, simulate_frames

    out: dict[str, Any] = {}
    rooms = ["paper"] if quick else ["paper", "pillars"]
    n = 16 if quick else 400
    for name in rooms:
        room = builtin_room(name)
        traj = DriveTrajectory.through_room(room, speed=1.5, yaw_rate=math.radians(60.0),
                                            duration=n * 0.125 + 1.0, seed=SEED)
        frames = simulate_frames(room, traj, n, seed=SEED, people=4)
        loc = Localizer(room)
        pe, he, ts, st = [], [], [], []
        for fr in frames:
            t0 = time.perf_counter()
            est = loc.update(fr.scan)
            ts.append(1000.0 * (time.perf_counter() - t0))
            st.append(est.status)
            if est.pose is None:
                continue
            e = _err(est.pose.as_array(), fr.truth_start.as_array())
            pe.append(math.hypot(e[0], e[1]))
            he.append(abs(e[2]))
        p = np.array(pe[1:])
        out[name] = {
            "frames": n,
            "mean_pos_mm": 1000 * float(p.mean()),
            "p95_pos_mm": 1000 * _pct(p, 95),
            "max_pos_mm": 1000 * float(p.max()),
            "mean_heading_deg": float(np.degrees(np.mean(he[1:]))),
            "tracking_share": st.count("tracking") / len(st),
            "ms_median": _pct(ts[1:], 50),
            "ms_p99": _pct(ts[1:], 99),
        }
    return out


# -------------------------------------------------------------------------------- speed
def _gicp_target(room: Room) -> Any:
    import small_gicp

    pts = []
    for x0, y0, x1, y1 in room.segments():
        length = math.hypot(x1 - x0, y1 - y0)
        k = max(2, int(length / 0.01))
        u = np.linspace(0.0, 1.0, k)
        pts.append(np.column_stack([x0 + u * (x1 - x0), y0 + u * (y1 - y0), np.zeros(k)]))
    P = np.vstack(pts)
    # Walls are extruded a little so 3D normal estimation sees planes, not lines.
    P = np.vstack([P + np.array([0.0, 0.0, z]) for z in (-0.1, -0.05, 0.0, 0.05, 0.1)])
    tgt = small_gicp.PointCloud(P)
    tree = small_gicp.KdTree(tgt)
    small_gicp.estimate_normals(tgt, tree, num_neighbors=20)
    return tgt, tree


def _speed(static: dict[str, Any], quick: bool) -> dict[str, Any]:
    """Tracking cost on the static sequences: every pose's first frame seeds the track, the
    next ones are timed. Every method gets the same frames and the same initial guess (the
    previous frame's pose); a second run starts all from truth + 2 cm / 0.5°."""
    from roompose.sim import builtin_room

    room = builtin_room("paper")
    per = static["frames_per_pose"]
    frames = static["_frames"][: (12 if quick else 60) * per]
    loc = Localizer(room)
    out: dict[str, Any] = {"frames": 0}
    seqs, upd_ts, upd_es, upd_pos = _track_static(loc, frames, per)
    out["frames"] = len(seqs)
    out["default_update"] = _timing(upd_ts, upd_es)
    # Apart, the two kinds of frame in it: the first after each pose's start (the velocity is
    # not known yet, so the prediction is loose and a correlative search seeds the fit) and the
    # later ones (the tracker's inner loop). Half are of each, so the median above is the
    # mean of the slowest later frame and the quickest first one.
    for label, pos in (("first", 1), ("steady", 2)):
        sel = [k for k, p in enumerate(upd_pos) if (p == 1) == (pos == 1)]
        out[f"default_update_{label}"] = _timing([upd_ts[k] for k in sel], [upd_es[k] for k in sel])
    guesses = {"prev": [p for _, p in seqs], "rough": _rough_guesses(seqs)}
    gicp: tuple[Any, Any] | None = None
    try:
        gicp = _gicp_target(room)  # small_gicp is optional
    except ImportError:
        out["small_gicp_plane_icp"] = {"skipped": "small_gicp is not installed (pip install roompose[bench])"}
    for label, inits in guesses.items():
        out[f"default_fit_{label}"] = _time_default_fit(loc, seqs, inits)
        if gicp is not None:
            out[f"small_gicp_plane_icp_{label}"] = _time_gicp(gicp, seqs, inits)
    out["paper_bruteforce"] = _bruteforce(room, [f for f, _ in seqs][: (1 if quick else 10)])
    return out


def _timing(ms: list[float], errs_m: list[float]) -> dict[str, float]:
    return {"ms_median": _pct(ms, 50), "ms_p99": _pct(ms, 99), "mean_pos_mm": 1000 * float(np.nanmean(errs_m))}


def _track_static(
    loc: Localizer, frames: list[Any], per: int
) -> tuple[list[tuple[Any, FloatArray]], list[float], list[float], list[int]]:
    """Track each pose's ``per`` frames from its first: the later frames with the previous
    pose estimate, each ``update``'s time (ms) and position error (m, nan without a pose),
    and its place after the pose's first frame (1, 2, ...)."""
    seqs: list[tuple[Any, FloatArray]] = []  # (frame, previous pose estimate)
    upd_ts, upd_es, upd_pos = [], [], []
    for k in range(0, len(frames), per):
        loc.reset()
        t = frames[k].truth_start
        loc.set_initial_pose(t.x, t.y, t.theta, 0.05, 0.02)
        est = loc.update(frames[k].scan)
        for j, f in enumerate(frames[k + 1 : k + per], start=1):
            assert est.pose is not None
            prev = est.pose.as_array()
            t0 = time.perf_counter()
            est = loc.update(f.scan)
            upd_ts.append(1000.0 * (time.perf_counter() - t0))
            upd_pos.append(j)
            upd_es.append(math.nan if est.pose is None else
                          float(np.hypot(*_err(est.pose.as_array(), f.truth_start.as_array())[:2])))
            seqs.append((f, prev))
    return seqs, upd_ts, upd_es, upd_pos


def _rough_guesses(seqs: list[tuple[Any, FloatArray]]) -> list[FloatArray]:
    """Truth + 2 cm in a random direction and ±0.5° per frame (seeded)."""
    rng = np.random.default_rng(SEED)
    rough = []
    for f, _ in seqs:
        a = rng.uniform(0, 2 * math.pi)
        rough.append(f.truth_start.as_array() + np.array(
            [0.02 * math.cos(a), 0.02 * math.sin(a), math.radians(0.5) * rng.choice([-1, 1])]))
    return rough


def _time_default_fit(loc: Localizer, seqs: list[tuple[Any, FloatArray]],
                      inits: list[FloatArray]) -> dict[str, float]:
    """The default method's prefilter + fit alone, from each given initial pose."""
    ts, es = [], []
    for (f, _), init in zip(seqs, inits, strict=True):
        t0 = time.perf_counter()
        fp = prefilter(f.scan)
        res = gn.fit(loc.field, fp.xy, init, scale_start=0.08, ranges=fp.ranges)
        ts.append(1000.0 * (time.perf_counter() - t0))
        es.append(float(np.hypot(*_err(res.pose, f.truth_start.as_array())[:2])))
    return _timing(ts, es)


def _time_gicp(gicp: tuple[Any, Any], seqs: list[tuple[Any, FloatArray]],
               inits: list[FloatArray]) -> dict[str, float]:
    """small_gicp's point-to-plane ICP on the same prefiltered points and initial poses."""
    import small_gicp

    tgt, tree = gicp
    ts, es = [], []
    for (f, _), init in zip(seqs, inits, strict=True):
        t0 = time.perf_counter()
        fp = prefilter(f.scan)
        src = small_gicp.PointCloud(np.column_stack([fp.xy, np.zeros(len(fp.xy))]))
        c, s = math.cos(init[2]), math.sin(init[2])
        M = np.eye(4)
        M[:2, :2] = [[c, -s], [s, c]]
        M[:2, 3] = init[:2]
        r = small_gicp.align(tgt, src, tree, M, registration_type="PLANE_ICP",
                             max_correspondence_distance=0.3, max_iterations=30)
        ts.append(1000.0 * (time.perf_counter() - t0))
        T = r.T_target_source
        e = _err(np.array([T[0, 3], T[1, 3], math.atan2(T[1, 0], T[0, 0])]),
                 f.truth_start.as_array())
        es.append(math.hypot(e[0], e[1]))
    return _timing(ts, es)


def _bruteforce(room: Room, frames: list[Any]) -> dict[str, Any]:
    try:
        from roompose.core.methods import make_localizer

        loc = make_localizer(room, "bruteforce")
    except (ImportError, ValueError) as exc:
        return {"skipped": f"bruteforce unavailable: {exc}"}
    ts, es = [], []
    for f in frames:
        loc.reset()
        t0 = time.perf_counter()
        est = loc.update(f.scan)
        ts.append(1000.0 * (time.perf_counter() - t0))
        if est.pose is not None:
            e = _err(est.pose.as_array(), f.truth_start.as_array())
            es.append(math.hypot(e[0], e[1]))
    return {"frames": len(frames), "ms_median": _pct(ts, 50),
            "mean_pos_mm": 1000 * float(np.mean(es)) if es else math.nan, "posed": len(es)}


# -------------------------------------------------------------------------------- relocalization
def _reloc(quick: bool) -> dict[str, Any]:
    from roompose.sim import StaticTrajectory, builtin_room, random_static_poses, simulate_frames

    out: dict[str, Any] = {}
    n = 3 if quick else 100
    for name in ["paper", "pillars", "racks"]:
        room = builtin_room(name)
        poses = random_static_poses(room, n, clearance=1.0, seed=SEED + 7)
        frames = simulate_frames(room, StaticTrajectory(poses, 1), seed=SEED + 7)
        loc = Localizer(room)
        for hint in (False, True):
            ok, amb, ts = 0, 0, []
            for fr in frames:
                loc.reset()
                # Without the device's own reflector pose and observations: contours only.
                scan = fr.scan if hint else dataclasses.replace(fr.scan, device_pose=None, reflectors=())
                t0 = time.perf_counter()
                est = loc.update(scan)
                ts.append(1000.0 * (time.perf_counter() - t0))
                amb += est.ambiguous
                if est.pose is not None and not est.ambiguous:
                    e = _err(est.pose.as_array(), fr.truth_start.as_array())
                    ok += math.hypot(e[0], e[1]) < 0.05 and abs(e[2]) < math.radians(2)
            key = f"{name} + device hint" if hint else name
            out[key] = {"attempts": n, "correct_share": ok / n, "ambiguous": amb,
                        "ms_median": _pct(ts, 50), "ms_p99": _pct(ts, 99), "ms_max": float(max(ts))}
    # A symmetric rectangle (no marker, no reflectors): the answer should be "ambiguous".
    paper = builtin_room("paper")
    outer = paper.outer
    assert outer is not None
    lo, hi = outer.min(axis=0), outer.max(axis=0)
    rect = Room(name="rect", polygons=(np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]],
                                                 [lo[0], hi[1]]]),))
    poses = random_static_poses(rect, n, clearance=1.0, seed=SEED + 8)
    frames = simulate_frames(rect, StaticTrajectory(poses, 1), seed=SEED + 8)
    loc = Localizer(rect)
    amb = 0
    for fr in frames:
        loc.reset()
        amb += loc.update(fr.scan).ambiguous
    out["symmetric_rectangle"] = {"attempts": n, "ambiguous_share": amb / n}
    return out


# -------------------------------------------------------------------------------- scale
def _scale(quick: bool) -> dict[str, Any]:
    from roompose.sim import StaticTrajectory, builtin_room, random_static_poses, simulate_frames

    room = builtin_room("warehouse")
    tracemalloc.start()
    t0 = time.perf_counter()
    loc = Localizer(room)
    load_s = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    n = 1 if quick else 20
    poses = random_static_poses(room, n, clearance=1.0, seed=SEED + 9)
    frames = simulate_frames(room, StaticTrajectory(poses, 2), seed=SEED + 9)
    rng = np.random.default_rng(SEED)
    hinted_ok, hinted_ts, free_ok, free_ts, track_ts = 0, [], 0, [], []
    for k in range(0, len(frames), 2):
        fr = frames[k]
        t = fr.truth_start.as_array()
        # Hinted: a hint up to 5 m off, searched within 20 m x 20 m (±10 m).
        h = t[:2] + rng.uniform(-5.0, 5.0, 2)
        loc.reset()
        loc.set_initial_pose(float(h[0]), float(h[1]), float(t[2]) + rng.uniform(-0.3, 0.3),
                             sigma_xy=10.0 / 3.0, sigma_theta=math.pi)
        t0 = time.perf_counter()
        est = loc.update(fr.scan)
        hinted_ts.append(1000.0 * (time.perf_counter() - t0))
        if est.pose is not None and not est.ambiguous:
            e = _err(est.pose.as_array(), t)
            hinted_ok += math.hypot(e[0], e[1]) < 0.05
        t0 = time.perf_counter()
        loc.update(frames[k + 1].scan)
        track_ts.append(1000.0 * (time.perf_counter() - t0))
        loc.reset()
        t0 = time.perf_counter()
        est = loc.update(fr.scan)
        free_ts.append(1000.0 * (time.perf_counter() - t0))
        if est.pose is not None and not est.ambiguous:
            e = _err(est.pose.as_array(), t)
            free_ok += math.hypot(e[0], e[1]) < 0.05
    return {
        "room": "150 m x 80 m, 40 rack rows",
        "load_s": load_s,
        "peak_mb": peak / 1e6,
        "field_res_m": loc.field.res,
        "attempts": n,
        "hinted_correct": hinted_ok,
        "hinted_ms_median": _pct(hinted_ts, 50),
        "hinted_ms_max": float(max(hinted_ts)),
        "unhinted_correct": free_ok,
        "unhinted_ms_median": _pct(free_ts, 50),
        "unhinted_ms_max": float(max(free_ts)),
        "track_ms_median": _pct(track_ts, 50),
    }


# -------------------------------------------------------------------------------- carmen
def _carmen(quick: bool, shared: Path) -> dict[str, Any]:
    from roompose.core.mapping import map_from_poses
    from roompose.runtime.carmen import read_carmen

    out: dict[str, Any] = {}
    logs = sorted((shared / "data" / "carmen").glob("*.log.gz"))
    if not logs:
        return {"skipped": f"no CARMEN logs under {shared.name}/data/carmen"}
    for log in logs[:1] if quick else logs:
        items = list(read_carmen(log))
        if quick:
            items = items[:24]
        scans = [s for s, _ in items]
        poses = [p for _, p in items]
        room = map_from_poses(scans[0::2], poses[0::2], log.name)
        loc = Localizer(room)
        first = poses[1]
        loc.set_initial_pose(first.x, first.y, first.theta, 0.05, 0.02)
        errs, fitted, ts = [], 0, []
        for scan, pose in zip(scans[1::2], poses[1::2], strict=True):
            t0 = time.perf_counter()
            est = loc.update(scan)
            ts.append(1000.0 * (time.perf_counter() - t0))
            fitted += est.status == "tracking" and est.reason is None
            if est.pose is not None:
                errs.append(math.hypot(est.pose.x - pose.x, est.pose.y - pose.y))
        m = len(scans[1::2])
        out[log.name.split(".")[0]] = {
            "scans_localized": m,
            "map_points": int(0 if room.points is None else len(room.points)),
            "median_err_m": _pct(errs, 50),
            "p95_err_m": _pct(errs, 95),
            "tracked_share": fitted / m,
            "ms_median": _pct(ts, 50),
        }
    return out


# -------------------------------------------------------------------------------- service drive
#: The service bench's drive (``benchmarks.service``: paper hall, 1 m/s, seed 3) and its length:
#: the emulator's recording at the full run's levels (97 s of scans at 8 Hz).
SERVICE_DRIVE_SEED = 3
SERVICE_DRIVE_FRAMES = 776


def service_drive_requests(frames: int) -> tuple[list[bytes], list[bytes]]:
    """The service bench's drive as its tracking worker receives it: the set-up requests
    (room, initial pose as the bench posts it) and one packed ``Localize`` per frame, each
    frame's answer encoded as the emulator sends it (CoLa A, DIST1 only: the service's
    ``NAVScanDataFormat 1 0``) and framed as a sensor session frames it; the worker decodes
    the payload."""
    import dataclasses as dc

    from roompose import nav350
    from roompose.runtime import workers as W
    from roompose.runtime.emulator import answer_for_frame
    from roompose.sim import DriveTrajectory, builtin_doc, builtin_room, simulate_frames

    room = builtin_room("paper")
    traj = DriveTrajectory.through_room(room, speed=1.0, seed=SERVICE_DRIVE_SEED)
    sim = simulate_frames(room, traj, frames, seed=SERVICE_DRIVE_SEED)
    first = sim[0].truth_start
    setup = [W.LoadRoom("s0", "paper", builtin_doc("paper")),
             W.InitialPose("s0", first.x, first.y, first.theta, 0.25, 0.1)]
    requests = []
    for f in sim:
        ans = dc.replace(answer_for_frame(f), wait=1, mask=2, rssi=None, angl=None)
        tel = nav350.frame_one(nav350.encode(ans, "A"), "A")
        requests.append(W.Localize("s0", W.ScanAnswer(tel.payload, tel.dialect), None))
    return ([W.pack(W.Envelope(k, r)) for k, r in enumerate(setup)],
            [W.pack(W.Envelope(100 + k, r)) for k, r in enumerate(requests)])


def replay_worker(setup: list[bytes], frames: list[bytes]) -> dict[str, Any]:
    """In a worker process (``w_init`` with the service's defaults): the set-up, then each frame
    as ``worker_main`` runs it, the thread CPU of unpickling the request, ``handle`` (decode and
    update) and pickling the reply apart, and of the decode alone (the same payload decoded
    once more, outside those three); and each frame's estimate."""
    from roompose import nav350
    from roompose.runtime import workers as W
    from roompose.settings import LocalizerSettings, PipelineSettings

    defaults = LocalizerSettings()  # what the service's pool passes to every worker
    # A tracking worker: the compiled search kernel only with ``search_kernel: all``.
    W.w_init(defaults.method, defaults.options, PipelineSettings().search_kernel == "all")
    for data in setup:
        env = W.unpack(data)
        if W.handle(env.body) is not True:
            raise RuntimeError(f"worker set-up failed: {type(env.body).__name__}")
    clock = time.thread_time_ns
    cpu = np.zeros((len(frames), 4), dtype=np.int64)
    estimates = []
    for k, data in enumerate(frames):
        c0 = clock()
        env = W.unpack(data)
        c1 = clock()
        out = W.handle(env.body)
        c2 = clock()
        W.pack(W.Envelope(env.call_id, out))
        c3 = clock()
        cpu[k, :3] = (c1 - c0, c2 - c1, c3 - c2)
        if not isinstance(out, W.LocalizeReply):
            raise RuntimeError(f"frame {k}: {out!r}")
        estimates.append(out.estimate)
        wire = env.body.scan
        if isinstance(wire, W.ScanAnswer):
            c4 = clock()
            nav350.decode_scan(wire.payload, wire.dialect)
            cpu[k, 3] = clock() - c4
    return {"cpu_ns": cpu, "estimates": estimates}


def _replay_child(conn: Any, setup: list[bytes], frames: list[bytes]) -> None:
    try:
        conn.send(replay_worker(setup, frames))
    except Exception as exc:  # the parent reports it
        conn.send({"error": f"{type(exc).__name__}: {exc}"})
    conn.close()


def _service_drive(quick: bool) -> dict[str, Any]:
    """The tracking worker's CPU per frame on the service bench's drive, without the service:
    a spawned process set up as the pool sets up its workers, fed the packed frames."""
    n = 40 if quick else SERVICE_DRIVE_FRAMES
    setup, frames = service_drive_requests(n)
    got = _replay(setup, frames)
    out = _replay_summary(got, frames)
    # Every second frame, as a sensor whose frames the pipeline drops (late) sees them: a 0.25 s
    # prediction is loose enough (position σ 14 cm, heading 10.7°, against 3.5 cm and 2.7° at
    # 8 Hz) that each frame also runs the tracker's seeding search, so an overloaded service
    # pays several times the CPU for each frame it still has time for.
    # The pipeline's answer (``bridge_late_frames``): the frames in between go along with the
    # next one and are fitted first, unpublished; ``handle`` then covers all of them.
    for step, key in ((2, "every_2nd_frame"), (4, "every_4th_frame")):
        for bridged in (False, True):
            sent = _bridged(frames, step) if bridged else frames[::step]
            gap = _replay_summary(_replay(setup, sent), sent)
            out[key + ("_bridged" if bridged else "")] = {
                k: gap[k] for k in ("frames", "handle", "statuses")}
    return out


def _bridged(frames: list[bytes], step: int) -> list[bytes]:
    """Every ``step``-th of the packed ``Localize`` requests, each carrying the scans of the
    ``step - 1`` before it as its bridge."""
    from roompose.runtime import workers as W

    out = [frames[0]]
    for k in range(step, len(frames), step):
        env = W.unpack(frames[k])
        req = env.body
        bridge = tuple(W.unpack(f).body.scan for f in frames[k - step + 1:k])
        out.append(W.pack(W.Envelope(env.call_id, W.Localize(req.sensor, req.scan, req.odometry, bridge))))
    return out


def _replay(setup: list[bytes], frames: list[bytes]) -> dict[str, Any]:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_replay_child, args=(child, setup, frames), daemon=True)
    proc.start()
    child.close()
    try:
        if not parent.poll(600):
            raise RuntimeError("the replay worker did not answer")
        got: dict[str, Any] = parent.recv()
    finally:
        proc.join(10)
        if proc.is_alive():
            proc.kill()
    if "error" in got:
        raise RuntimeError(got["error"])
    return got


def _replay_summary(got: dict[str, Any], frames: list[bytes]) -> dict[str, Any]:
    n = len(frames)
    cpu_ms = got["cpu_ns"] / 1e6
    total = cpu_ms[:, :3].sum(axis=1)
    out: dict[str, Any] = {"frames": n, "request_bytes_median": int(np.median([len(f) for f in frames]))}
    for label, col in (("unpickle", cpu_ms[:, 0]), ("handle", cpu_ms[:, 1]),
                       ("pickle", cpu_ms[:, 2]), ("total", total), ("decode", cpu_ms[:, 3])):
        out[label] = {"ms_median": _pct(col, 50), "ms_mean": float(col.mean()), "ms_p99": _pct(col, 99)}
    status = [e.status for e in got["estimates"]]
    out["statuses"] = {s: status.count(s) for s in sorted(set(status))}
    return out


# -------------------------------------------------------------------------------- entry points
def run(quick: bool = False, shared: Path | None = None) -> dict[str, Any]:
    shared = shared or _shared_dir()
    res: dict[str, Any] = {}
    static = _static(quick)
    res["speed"] = _speed(static, quick)
    static.pop("_frames", None)
    res["static"] = static
    res["driving"] = _driving(quick)
    res["relocalization"] = _reloc(quick)
    res["scale"] = _scale(quick)
    res["carmen"] = _carmen(quick, shared)
    res["service_drive"] = _service_drive(quick)
    return res


def _f(v: Any, nd: int = 2) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.{nd}f}"
    return str(v)


def table(result: dict[str, Any]) -> str:
    sections = [
        _static_rows(result.get("static", {})),
        _driving_rows(result.get("driving", {})),
        _speed_rows(result.get("speed", {})),
        _relocalization_rows(result.get("relocalization", {})),
        _scale_rows(result.get("scale", {})),
        _carmen_rows(result.get("carmen", {})),
        _service_drive_rows(result.get("service_drive", {})),
    ]
    return "\n\n".join("\n".join(rows) for rows in sections if rows)


def _static_rows(st: dict[str, Any]) -> list[str]:
    d = st.get("drawn", {})
    rc = "/".join(_f(v) for v in d.get("rms_over_crlb_xyz", []))
    lines = [f"static, paper hall vs drawn room: mean {_f(d.get('mean_pos_mm'), 3)} mm, "
             f"RMS {_f(d.get('rms_pos_mm'), 3)} mm, heading {_f(d.get('mean_heading_deg'), 4)} deg, "
             f"RMS/CRLB x,y,th {rc}, CRLB {_f(d.get('crlb_pos_mm'), 3)} mm, tracking "
             f"{_f(d.get('track_ms_median'), 3)} ms median (first frame after a start "
             f"{_f(d.get('track_first_ms_median'), 3)}, later {_f(d.get('track_steady_ms_median'), 3)})"]
    sv = st.get("surveyed", {})
    if "mean_pos_mm" in sv:
        lines.append(f"static vs room surveyed by roompose (after SE(2) fit): mean "
                     f"{_f(sv['mean_pos_mm'], 3)} mm, heading {_f(sv['mean_heading_deg'], 4)} deg "
                     f"({sv['tracked']} frames tracked, survey {_f(sv['survey_s'], 1)} s)")
    else:
        lines.append(f"static vs surveyed room: {sv}")
    return lines


def _driving_rows(driving: dict[str, Any]) -> list[str]:
    lines = [f"{'driving 1.5 m/s, 60°/s, 4 people':36} {'mean mm':>8} {'p95 mm':>8} "
             f"{'max mm':>8} {'head °':>7} {'tracked':>8} {'ms med':>7} {'ms p99':>7}"]
    for name, r in driving.items():
        lines.append(f"{name:36} {_f(r['mean_pos_mm']):>8} {_f(r['p95_pos_mm']):>8} "
                     f"{_f(r['max_pos_mm']):>8} {_f(r['mean_heading_deg'], 3):>7} "
                     f"{_f(r['tracking_share']):>8} {_f(r['ms_median']):>7} {_f(r['ms_p99']):>7}")
    return lines


def _speed_rows(sp: dict[str, Any]) -> list[str]:
    lines = [f"{'speed (same frames, same guesses)':36} {'ms med':>8} {'ms p99':>8} {'mean mm':>8}"]
    for k in ("default_update", "default_update_first", "default_update_steady", "default_fit_prev", "small_gicp_plane_icp_prev", "default_fit_rough",
              "small_gicp_plane_icp_rough", "paper_bruteforce"):
        r = sp.get(k, {})
        if "ms_median" in r:
            lines.append(f"{k:36} {_f(r['ms_median'], 3):>8} {_f(r.get('ms_p99', math.nan), 3):>8} "
                         f"{_f(r['mean_pos_mm'], 3):>8}")
        elif r:
            lines.append(f"{k:36} {r}")
    return lines


def _relocalization_rows(reloc: dict[str, Any]) -> list[str]:
    lines = [f"{'relocalization (no prior)':36} {'correct':>8} {'ambig.':>7} {'ms med':>8} {'ms p99':>8}"]
    for name, r in reloc.items():
        if name == "symmetric_rectangle":
            lines.append(f"{'symmetric rectangle':36} ambiguous reported in {_f(r['ambiguous_share'])} "
                         f"of {r['attempts']}")
        else:
            lines.append(f"{name:36} {_f(r['correct_share']):>8} {r['ambiguous']:>7} "
                         f"{_f(r['ms_median'], 1):>8} {_f(r['ms_p99'], 1):>8}")
    return lines


def _scale_rows(sc: dict[str, Any]) -> list[str]:
    """The warehouse line, or none when the scale section did not run."""
    if not sc:
        return []
    return [f"warehouse {sc['room']}: load {_f(sc['load_s'])} s, peak {_f(sc['peak_mb'], 0)} MB; "
            f"hinted (±10 m) {sc['hinted_correct']}/{sc['attempts']} in "
            f"{_f(sc['hinted_ms_median'], 0)} ms median (max {_f(sc['hinted_ms_max'], 0)}); "
            f"unhinted {sc['unhinted_correct']}/{sc['attempts']} in "
            f"{_f(sc['unhinted_ms_median'], 0)} ms median (max {_f(sc['unhinted_ms_max'], 0)}); "
            f"tracking {_f(sc['track_ms_median'])} ms"]


def _carmen_rows(carmen: dict[str, Any]) -> list[str]:
    lines = [f"{'CARMEN (map: even scans; odd localized)':40} {'scans':>6} {'median m':>9} "
             f"{'p95 m':>7} {'tracked':>8}"]
    for name, r in carmen.items():
        if isinstance(r, dict):
            lines.append(f"{name:40} {r['scans_localized']:>6} {_f(r['median_err_m'], 3):>9} "
                         f"{_f(r['p95_err_m'], 3):>7} {_f(r['tracked_share']):>8}")
        else:
            lines.append(f"{name:40} {r}")
    return lines


def _service_drive_rows(sd: dict[str, Any]) -> list[str]:
    if not sd:
        return []
    lines = [f"{'service drive, worker CPU per frame':36} {'ms med':>8} {'ms mean':>8} {'ms p99':>8}"]
    labels = {"unpickle": "unpickle the request", "handle": "handle (decode + update)",
              "pickle": "pickle the reply", "total": "total", "decode": "  of which decode"}
    for k, label in labels.items():
        r = sd[k]
        lines.append(f"{'  ' + label:36} {_f(r['ms_median'], 3):>8} {_f(r['ms_mean'], 3):>8} "
                     f"{_f(r['ms_p99'], 3):>8}")
    st = ", ".join(f"{s} {c}" for s, c in sd["statuses"].items())
    lines.append(f"  ({sd['frames']} frames, request {sd['request_bytes_median']} B median; {st})")
    for key, label in (("every_2nd_frame", "handle, every 2nd frame (0.25 s)"),
                       ("every_2nd_frame_bridged", "  the one between fitted first"),
                       ("every_4th_frame", "handle, every 4th frame (0.5 s)"),
                       ("every_4th_frame_bridged", "  the three between fitted first")):
        gap = sd.get(key)
        if gap:
            r = gap["handle"]
            st = ", ".join(f"{s} {c}" for s, c in gap["statuses"].items())
            lines.append(f"{'  ' + label:36} {_f(r['ms_median'], 3):>8} {_f(r['ms_mean'], 3):>8} "
                         f"{_f(r['ms_p99'], 3):>8}  ({gap['frames']} frames; {st})")
    return lines


__all__ = ["replay_worker", "run", "service_drive_requests", "table"]

