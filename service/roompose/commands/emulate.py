"""``roompose emulate``: serve a simulated NAV-350 on TCP (loopback by default).

    roompose emulate --scene paper                       # CoLa A or B, detected per client
    roompose emulate --room hall.json --port 2112 --dialect B --people 3 --seed 4
    roompose emulate --replay rec.cola                   # serve a recording instead
    roompose emulate --scene racks --drop-after 40       # fault injection for client tests

The vehicle drives with the wall clock (``--trajectory drive``, the default) or stands at
random poses (``static:N``, 8 frames each unless ``--frames-per-pose``). One line
``listening on HOST:PORT`` goes to stdout once the port is open (``--port 0`` picks one).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys

from roompose.commands.sim import add_scene_arguments, build_trajectory, load_room, sensor_model
from roompose.errors import InputError

HELP = "serve a simulated NAV-350 on TCP"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scene_arguments(p, room_is_input=True)
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=2111, help="TCP port (default 2111; 0 = any)")
    p.add_argument("--dialect", choices=["auto", "A", "B"], default="auto",
                   help="CoLa dialect of the port (default auto: follow the client)")
    p.add_argument("--port-b", type=int, default=None, metavar="PORT",
                   help="also listen on PORT with CoLa B, as a device's port 2112")
    p.add_argument("--replay", metavar="REC.cola", default=None,
                   help="answer polls from this recording instead of simulating")
    p.add_argument("--mode", type=int, default=1, choices=range(5),
                   help="operating mode at start (default 1, standby)")
    p.add_argument("--seconds", type=float, default=None, help="stop after N seconds")
    f = p.add_argument_group("fault injection")
    f.add_argument("--drop-after", type=int, default=None, metavar="N",
                   help="close the connection after N answers")
    f.add_argument("--stall-after", type=int, default=None, metavar="N",
                   help="stop answering after N answers")
    f.add_argument("--stall-seconds", type=float, default=None,
                   help="how long a stall lasts (default: until the client hangs up)")
    f.add_argument("--corrupt-at", type=int, default=None, metavar="N",
                   help="damage the N-th answer on the wire")
    f.add_argument("--answer-delay", type=float, default=0.0, metavar="S",
                   help="answer every request S seconds late")
    f.add_argument("--fault-connections", type=int, default=1, metavar="N",
                   help="connections the count-based faults hit (default 1; 0 = all)")


async def _serve(emu: object, host: str, port: int, seconds: float | None,
                 port_b: int | None = None) -> None:
    from roompose.runtime.emulator import NavEmulator

    assert isinstance(emu, NavEmulator)
    try:
        h, p = await emu.start(host, port)
    except OSError as exc:
        raise InputError(f"cannot listen on {host}:{port}: {exc.strerror}") from None
    print(f"listening on {h}:{p}", flush=True)
    if port_b is not None:
        try:
            hb, pb = await emu.add_port(host, port_b, "B")
        except OSError as exc:
            await emu.stop()
            raise InputError(f"cannot listen on {host}:{port_b}: {exc.strerror}") from None
        print(f"listening on {hb}:{pb} (CoLa B)", flush=True)
    try:
        if seconds is None:
            await emu.serve_forever()
        else:
            await asyncio.sleep(seconds)
    finally:
        await emu.stop()


def run(args: argparse.Namespace) -> int:
    from roompose.runtime.emulator import Faults, NavEmulator, load_replay

    for name in ("drop_after", "stall_after", "corrupt_at"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise InputError(f"--{name.replace('_', '-')} must be >= 1")
    if args.answer_delay < 0 or (args.seconds is not None and args.seconds <= 0):
        raise InputError("--answer-delay must be >= 0 and --seconds > 0")
    for flag, port in (("--port", args.port), ("--port-b", args.port_b)):
        # asyncio raises OverflowError (not OSError) for these, which escaped as a traceback.
        if port is not None and not 0 <= port <= 65535:
            raise InputError(f"{flag} must be 0..65535, not {port}")
    faults = Faults(
        drop_after=args.drop_after, stall_after=args.stall_after,
        stall_seconds=args.stall_seconds, corrupt_at=args.corrupt_at,
        answer_delay=args.answer_delay,
        connections=None if args.fault_connections == 0 else args.fault_connections,
    )
    dialect = None if args.dialect == "auto" else args.dialect
    if args.replay:
        emu = NavEmulator(replay=load_replay(args.replay), dialect=dialect, faults=faults,
                          initial_mode=args.mode)
        what = f"replaying {args.replay}"
    else:
        room = load_room(args, "room")
        if (args.trajectory or "").startswith("static") and args.frames_per_pose == 1:
            args.frames_per_pose = 8  # a second at each pose
        traj = build_trajectory(args, room, "drive:3600")
        emu = NavEmulator(room, traj, sensor_model(args), args.seed, people=args.people,
                          dialect=dialect, faults=faults, initial_mode=args.mode)
        what = f"room {room.name!r}"
    print(f"roompose emulate: NAV-350 ({what}, CoLa {args.dialect})", file=sys.stderr)
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(_serve(emu, args.host, args.port, args.seconds, args.port_b))
    return 0
