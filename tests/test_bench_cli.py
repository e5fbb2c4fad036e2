"""`roompose bench --quick` says what it does not measure and keeps client logs out of tables."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from roompose.benchmarks import service as service_bench
from roompose.cli import main


def test_quick_bench_says_what_it_measures_and_quiets_client_logs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    httpx_log = logging.getLogger("httpx")
    before = httpx_log.level
    try:
        httpx_log.setLevel(logging.NOTSET)  # as after `--log-level INFO`: the root's INFO
        assert main(["bench", "--only", "codec", "--quick", "--output-dir", str(tmp_path)]) == 0
        out = capsys.readouterr().out
        assert out.startswith("quick run: ") and "without --quick" in out
        assert (tmp_path / "codec-quick.json").exists()
        # The service and mqtt areas drive httpx; its per-request INFO lines went into tables.
        assert httpx_log.getEffectiveLevel() >= logging.WARNING
        assert logging.getLogger("httpcore").getEffectiveLevel() >= logging.WARNING
    finally:
        httpx_log.setLevel(before)


def test_quick_service_table_has_no_capacity_figure() -> None:
    level = {"sensors": 2, "frames_per_s": 16.0, "expected_per_s": 16, "drops": 0,
             "latency_ms_p50": 3.0, "latency_ms_p99": 40.0, "latency_ms_max": 50.0,
             "cpu_percent": 20.0, "rss_mb": 300.0}
    quick = service_bench.table({"quick": True, "levels": [level], "max_sensors_meeting_target": 0})
    # Before: "max sensors … meeting target: 0", read as a failed capacity measurement.
    assert "max sensors with" not in quick and "no capacity figure" in quick
    full = service_bench.table({"quick": False, "levels": [level], "max_sensors_meeting_target": 8})
    assert "max sensors with p50<=5 ms, p99<=20 ms, no drops: 8" in full


def test_kidnapped_row_says_what_the_sensor_ran_on_its_tracking_worker() -> None:
    """The others' p99 swings with the machine by more than a wrong-room sensor's few frames
    on its tracking worker move it, so the table also says how many ran there and their CPU."""
    level = {"sensors": 32, "frames_per_s": 256.0, "expected_per_s": 256, "drops": 0,
             "latency_ms_p50": 3.0, "latency_ms_p99": 20.0, "latency_ms_max": 50.0,
             "cpu_percent": 60.0, "rss_mb": 500.0}
    kid = {**level, "latency_ms_p99": 24.0, "others_latency_ms_p99": 22.5, "kidnapped_compute_ms_p50": 11.8,
           "kidnapped_on_tracking_worker": {"frames": 14, "lane_frames": 133, "cpu_ms": 109.0,
                                            "max_cpu_ms": 17.4}}
    out = service_bench.table({"quick": False, "levels": [level], "kidnapped": kid,
                               "max_sensors_meeting_target": 32})
    assert "the others' p99 22.5 ms vs 20.0 ms without it" in out
    assert "its frames on its tracking worker: 14 (109.0 ms of CPU, the dearest 17.4 ms), " \
           "in the search lane: 133" in out


def test_cluster_bench_counts_lost_poses_and_says_when_it_cannot_run() -> None:
    from roompose.benchmarks import cluster

    # 8 Hz arrivals up to 9.875 s, then none until 12 s: 17 periods, 16 poses missing; the
    # 1 s hole before ``after`` is not this failover's.
    ts = [k * 0.125 for k in range(80)] + [12.0 + k * 0.125 for k in range(8)]
    ts = [t for t in ts if not 2.0 < t < 3.0]
    assert cluster.lost_slots(ts, after=9.0) == 16
    assert cluster.lost_slots([0.0, 0.125, 0.25], after=0.0) == 0
    assert cluster.table({"error": "no PostgreSQL server"}) == "cluster: no PostgreSQL server"


def test_cluster_fleet_level_holds_only_at_8_hz_without_drops_and_names_the_largest() -> None:
    from roompose.benchmarks import cluster, cluster_fleet

    def row(inst: str, localized: int, drops: int = 0, late: int = 0,
            status: str = "tracking") -> dict[str, object]:
        return {"instance": inst, "localized": localized, "drops": drops, "late": late,
                "status": status}

    before = {"s1": row("a", 100), "s2": row("b", 100)}
    ok = cluster_fleet.judge(before, {"s1": row("a", 180), "s2": row("b", 178)}, 10.0,
                             {"s1", "s2"})
    assert ok["ok"] and ok["min_rate_hz"] == 7.8 and ok["need_hz"] == 7.6
    slow = cluster_fleet.judge(before, {"s1": row("a", 180), "s2": row("b", 170)}, 10.0,
                               {"s1", "s2"})
    assert not slow["ok"] and slow["min_rate_hz"] == 7.0
    dropped = cluster_fleet.judge(before, {"s1": row("a", 180, drops=1), "s2": row("b", 180)},
                                  10.0, {"s1", "s2"})
    assert not dropped["ok"] and dropped["drops"] == 1
    moved = cluster_fleet.judge(before, {"s1": row("c", 180), "s2": row("b", 180)}, 10.0,
                                {"s1", "s2"})
    assert not moved["ok"]  # a sensor that changed owner in the window did not keep up
    lost = cluster_fleet.judge(before, {"s1": row("a", 180, status="lost"), "s2": row("b", 180)},
                               10.0, {"s1", "s2"})
    assert not lost["ok"] and not lost["all_tracking"]
    level = {"sensors": 12, "ok": True, "min_rate_hz": 7.9, "need_hz": 7.6, "drops": 0, "late": 0,
             "instances": {"a": {"sensors": 4, "median_ms": 9.0, "p95_ms": 20.0}},
             "load_window": [[1.0], [2.0]]}
    text = cluster.table({"fleet": [level, {"sensors": 18, "ok": False, "why": "x", "load": [3]}],
                          "instances": 3, "window_s": 20.0, "load_start": [1.0],
                          "largest": level})
    assert "largest fleet kept at 8 Hz: 12" in text and "18 sensors  does not hold: x" in text
