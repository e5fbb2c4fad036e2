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
