"""``roompose sim``: simulate a data set — a ``.cola`` recording, its ground truth and the room.

    roompose sim --scene paper --trajectory static:100 [--frames-per-pose K] \\
                 --output rec.cola --truth truth.jsonl [--room room.json] [--dialect A|B] \\
                 [--seed N] [--people N] [--noise SIGMA] [--odometry ODOM.jsonl]
    roompose sim --scene racks --trajectory drive:60 --output drive.cola --truth drive.jsonl

The recording holds what a NAV-350 sends to a client polling ``mNPOSGetData 1 2`` — for every
frame the ``sMA`` acknowledgement and the ``sAN`` answer — so every reader of recordings
accepts it. The truth file has one JSON line per frame (``stamp_ms``, the pose at scan start as
``x, y, theta``, the pose at the last beam as ``end``). ``--room`` writes the room document
(``--input-room`` simulates a room document of your own instead of a built-in scene).
``--odometry`` also simulates wheel odometry (``roompose.sim.odometry``: scale error, heading
bias, slip): every 50 Hz reading as a JSON line (``stamp`` ms, cumulative ``x, y, theta`` and
measured ``vx, vy, omega``: the REST/MQTT odometry sample), and after each frame's answer the
``sMN mNPOSSetSpeed`` a client would have sent, so the recording carries odometry too
(its velocity is the mean over the time to the next one: see ``sim.odometry.held_twists``).
The same arguments and seed give byte-identical files.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from roompose.core.room import Room, parse_room, room_to_doc
from roompose.errors import InputError

HELP = "simulate a data set: recording, ground truth and room document"


# ------------------------------------------------------------------ shared with emulate
def add_scene_arguments(p: argparse.ArgumentParser, *, room_is_input: bool) -> None:
    """Scene, trajectory, sensor-model and people options (``sim`` and ``emulate``)."""
    from roompose.sim import BUILTIN_SCENES

    g = p.add_mutually_exclusive_group()
    g.add_argument("--scene", choices=BUILTIN_SCENES, default=None,
                   help="built-in scene (default paper)")
    if room_is_input:
        g.add_argument("--room", metavar="ROOM.json", default=None,
                       help="simulate this roompose.room/1 document")
    else:
        g.add_argument("--input-room", metavar="ROOM.json", default=None,
                       help="simulate this roompose.room/1 document instead of a scene")
    p.add_argument("--trajectory", default=None, metavar="SPEC",
                   help="static:N (N random poses) or drive:SECONDS (a smooth loop)")
    p.add_argument("--frames-per-pose", type=int, default=1, metavar="K",
                   help="frames at each static pose (default 1; emulate: 8)")
    p.add_argument("--speed", type=float, default=1.5, help="drive speed, m/s (default 1.5)")
    p.add_argument("--yaw-rate", type=float, default=1.047,
                   help="yaw rate in turns, rad/s (default 1.047)")
    p.add_argument("--clearance", type=float, default=1.0,
                   help="distance kept from walls by poses and drives, m (default 1.0)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--people", type=int, default=0, help="people walking through the room")
    p.add_argument("--noise", type=float, default=0.012, metavar="SIGMA",
                   help="range noise 1-sigma, m (default 0.012)")
    p.add_argument("--bias", type=float, default=0.0, metavar="SIGMA",
                   help="per-scan range bias 1-sigma, m (default 0)")
    p.add_argument("--dropout", type=float, default=0.0, metavar="P",
                   help="probability that a beam returns nothing (default 0)")
    p.add_argument("--no-mixed-pixels", action="store_true",
                   help="first echo instead of blended returns at depth jumps")


def load_room(args: argparse.Namespace, input_attr: str) -> Room:
    from roompose.sim import builtin_room

    path = getattr(args, input_attr, None)
    if path:
        try:
            doc = json.loads(Path(path).read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
        return parse_room(room_document(doc))
    return builtin_room(args.scene or "paper")


def room_document(doc: Any) -> Any:
    """The room document itself, also from a downloaded ``GET /rooms/{id}`` answer.

    That answer wraps the document (``{id, version, …, document}``); feeding it to a command
    used to fail on ``$.active_for: unknown key``.
    """
    if isinstance(doc, dict) and "format" not in doc and isinstance(doc.get("document"), dict):
        return doc["document"]
    return doc


def sensor_model(args: argparse.Namespace) -> Any:
    from roompose.sim import SensorModel

    if args.noise < 0 or args.bias < 0 or not 0.0 <= args.dropout <= 1.0:
        raise InputError("--noise and --bias must be >= 0, --dropout in [0, 1]")
    return SensorModel(range_sigma=args.noise, bias_sigma=args.bias, dropout=args.dropout,
                       mixed_pixels=not args.no_mixed_pixels)


def build_trajectory(args: argparse.Namespace, room: Room, default: str) -> Any:
    """The trajectory of ``--trajectory static:N | drive[:SECONDS]``."""
    from roompose.sim import DriveTrajectory, StaticTrajectory, random_static_poses

    spec = args.trajectory or default
    kind, _, val = spec.partition(":")
    try:
        if kind == "static":
            n = int(val or 100)
            if n < 1 or args.frames_per_pose < 1:
                raise InputError("static:N needs N >= 1 and --frames-per-pose >= 1")
            poses = random_static_poses(room, n, clearance=args.clearance, seed=args.seed)
            return StaticTrajectory(poses, args.frames_per_pose)
        if kind == "drive":
            seconds = float(val or 60.0)
            if seconds <= 0:
                raise InputError("drive:SECONDS needs SECONDS > 0")
            return DriveTrajectory.through_room(room, speed=args.speed, yaw_rate=args.yaw_rate,
                                                duration=seconds, seed=args.seed,
                                                clearance=args.clearance)
    except ValueError:
        raise InputError(f"--trajectory {spec!r}: expected static:N or drive:SECONDS") from None
    raise InputError(f"--trajectory {spec!r}: expected static:N or drive:SECONDS")


# ------------------------------------------------------------------ sim
def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scene_arguments(p, room_is_input=False)
    p.add_argument("--output", required=True, metavar="REC.cola", help="recording to write")
    p.add_argument("--truth", metavar="TRUTH.jsonl", default=None, help="ground truth to write")
    p.add_argument("--room", metavar="ROOM.json", default=None,
                   help="write the room document here")
    p.add_argument("--dialect", choices=["A", "B"], default="B", help="CoLa dialect (default B)")
    p.add_argument("--frames", type=int, default=None,
                   help="number of frames (default: the whole trajectory)")
    p.add_argument("--odometry", metavar="ODOM.jsonl", default=None,
                   help="simulate wheel odometry: write it here and into the recording")
    p.add_argument("--odom-scale", type=float, default=0.02,
                   help="odometry scale error (default 0.02: 2 %% too long)")
    p.add_argument("--odom-bias", type=float, default=0.5, metavar="DEG_PER_M",
                   help="odometry heading bias, degrees per metre driven (default 0.5)")
    p.add_argument("--odom-slip", type=float, default=0.02, metavar="FRACTION",
                   help="slip noise, 1-sigma fraction of each step (default 0.02)")


def write_dataset(room: Room, trajectory: Any, model: Any, *, seed: int, people: int,
                  dialect: str, output: Path, truth: Path | None, room_out: Path | None,
                  n_frames: int | None = None, odometry: Path | None = None,
                  odometry_model: Any = None) -> int:
    """Simulate and write the files; returns the number of frames."""
    from roompose import nav350
    from roompose.runtime.emulator import answer_for_frame
    from roompose.sim import FrameSimulator, held_twists, readings_per_frame, simulate_odometry

    sim = FrameSimulator(room, trajectory, seed=seed, model=model, people=people)
    n = n_frames if n_frames is not None else trajectory.frame_count(model.scan_period)
    ack = nav350.encode(nav350.MethodAck("mNPOSGetData"), dialect)  # type: ignore[arg-type]
    speeds: list[bytes] = []
    if odometry is not None:
        readings = simulate_odometry(trajectory, int(n) * model.scan_period,
                                     model=odometry_model, seed=seed)
        with odometry.open("w", encoding="utf-8") as odom_f:
            for r in readings:
                odom_f.write(json.dumps(r.to_json(), separators=(",", ":")) + "\n")
        speeds = [
            nav350.encode(nav350.speed_request(r.vx_m_s, r.vy_m_s, r.omega_rad_s, r.stamp_ms),
                          dialect)  # type: ignore[arg-type]
            for r in held_twists(readings_per_frame(readings, model.scan_period))
        ]
    truth_f = truth.open("w", encoding="utf-8") if truth else None
    try:
        with output.open("wb") as rec:
            for k in range(int(n)):
                frame = sim.frame(k)
                rec.write(ack)
                rec.write(nav350.encode(answer_for_frame(frame), dialect))  # type: ignore[arg-type]
                if k < len(speeds):
                    rec.write(speeds[k])  # sent after the answer, as the client does
                if truth_f:
                    truth_f.write(json.dumps(frame.to_truth_json(), separators=(",", ":")) + "\n")
    finally:
        if truth_f:
            truth_f.close()
    if room_out:
        room_out.write_text(json.dumps(room_to_doc(room), indent=2) + "\n", encoding="utf-8")
    return int(n)


def odometry_model(args: argparse.Namespace) -> Any:
    import math

    from roompose.sim import OdometryModel

    if args.odom_slip < 0:
        raise InputError("--odom-slip must be >= 0")
    return OdometryModel(scale_error=args.odom_scale,
                         heading_bias_rad_per_m=math.radians(args.odom_bias),
                         slip_fraction=args.odom_slip, turn_fraction=1.5 * args.odom_slip)


def run(args: argparse.Namespace) -> int:
    room = load_room(args, "input_room")
    model = sensor_model(args)
    traj = build_trajectory(args, room, "static:100")
    if args.frames is not None and args.frames < 1:
        raise InputError("--frames must be >= 1")
    n = write_dataset(room, traj, model, seed=args.seed, people=args.people,
                      dialect=args.dialect, output=Path(args.output),
                      truth=Path(args.truth) if args.truth else None,
                      room_out=Path(args.room) if args.room else None, n_frames=args.frames,
                      odometry=Path(args.odometry) if args.odometry else None,
                      odometry_model=odometry_model(args))
    print(f"simulated {n} frames of {room.name!r} to {args.output}"
          + (f", truth {args.truth}" if args.truth else "")
          + (f", odometry {args.odometry}" if args.odometry else "")
          + (f", room {args.room}" if args.room else ""), file=sys.stderr)
    return 0
