"""The pure placement: even spread, the same answer everywhere, few moves on join/leave."""

from __future__ import annotations

import math
import random
from collections import Counter

import pytest

from roompose.cluster.placement import moved, place


def ids(prefix: str, n: int) -> list[str]:
    return [f"{prefix}-{k:03d}" for k in range(n)]


@pytest.mark.parametrize(("n", "k"), [(12, 3), (12, 4), (200, 7), (5, 8), (1, 1)])
def test_every_sensor_placed_at_most_ceil_n_over_live_each(n: int, k: int) -> None:
    sensors, inst = ids("fl", n), ids("inst", k)
    p = place(sensors, inst)
    assert set(p) == set(sensors)
    assert set(p.values()) <= set(inst)
    assert max(Counter(p.values()).values()) <= math.ceil(n / k)


def test_twelve_over_three_is_four_each_and_over_four_three_each() -> None:
    sensors = ids("fl", 12)
    assert sorted(Counter(place(sensors, ["a", "b", "c"]).values()).values()) == [4, 4, 4]
    assert sorted(Counter(place(sensors, ["a", "b", "c", "d"]).values()).values()) == [3] * 4


def test_same_answer_whatever_the_order_of_the_inputs() -> None:
    sensors, inst = ids("fl", 40), ids("inst", 5)
    rng = random.Random(3)
    s2, i2 = sensors[:], inst[:]
    rng.shuffle(s2)
    rng.shuffle(i2)
    assert place(sensors, inst) == place(s2, i2)


def test_no_instances_or_no_sensors_place_nothing() -> None:
    assert place(ids("fl", 3), []) == {}
    assert place([], ["a"]) == {}


@pytest.mark.parametrize("seed", range(5))
def test_leave_and_join_move_close_to_the_minimum(seed: int) -> None:
    rng = random.Random(seed)
    n, k = rng.randint(20, 120), rng.randint(3, 8)
    sensors = ids(f"s{seed}", n)
    inst = ids(f"i{seed}", k)
    before = place(sensors, inst)
    gone = inst[rng.randrange(k)]
    after = place(sensors, [i for i in inst if i != gone])
    must = {s for s, o in before.items() if o == gone}
    # Every sensor of the leaver moves; of the others only a few that overflow the new cap.
    assert must <= moved(before, after)
    assert len(moved(before, after)) <= len(must) + math.ceil(n / k)
    joined = place(sensors, [*inst, "newcomer"])
    took = {s for s, o in joined.items() if o == "newcomer"}
    assert len(took) >= n // (k + 1) - 1
    # Nothing moves between the old instances beyond the overflow of the smaller cap.
    assert len(moved(before, joined) - took) <= math.ceil(n / (k + 1))


def test_notify_payloads_stay_under_the_postgresql_limit_and_round_trip() -> None:
    from roompose.cluster.poseshare import pack, unpack

    msgs = [{"sensor": f"fl-{k:03d}", "seq": k, "pad": "x" * 400} for k in range(60)]
    payloads = pack("inst-a", msgs, 1234.5)
    assert len(payloads) > 1
    assert all(len(p.encode()) < 8000 for p in payloads)
    back = [unpack(p) for p in payloads]
    assert {(o, t) for o, t, _ in back} == {("inst-a", 1234.5)}
    assert [m for _, _, ms in back for m in ms] == msgs


def test_a_shared_pose_is_the_same_message_on_the_other_side() -> None:
    import json

    from roompose.poses import DeviceOut, PoseMessage

    msg = PoseMessage(
        sensor="fl-07", seq=12, stamp="2026-12-13T08:00:00.125Z", sensor_ts_ms=1234567,
        x=1.2345, y=-0.5, theta=0.1234,
        covariance=((1e-6, 0.0, 0.0), (0.0, 1e-6, 0.0), (0.0, 0.0, None)),
        quality=0.97, status="tracking", room_id="hall-a@3", matched_ratio=0.93,
        latency_ms=None, reason="why", degenerate=True,
        device=DeviceOut(1.236, -0.498, 0.1231, 4),
    )
    assert PoseMessage.from_json(json.loads(json.dumps(msg.to_json()))) == msg
    with pytest.raises(ValueError):
        PoseMessage.from_json({**msg.to_json(), "status": "bogus"})
