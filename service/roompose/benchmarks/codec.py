"""Codec speed: decode (and to_scan) time of a full 1440-point NAV-350 answer, CoLa A and B.

Targets (issue 2): decode ≤ 1 ms for CoLa A, ≤ 0.3 ms for CoLa B, on this machine.
The answer is the typical one of PROTOCOL.md: pose + optional pose block, 3 reflectors,
DIST1 and RSSI1 with 1440 values each, from a fixed seed.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from roompose import nav350

TARGET_MS = {"A": 1.0, "B": 0.3}


def sample_answer(seed: int = 0) -> nav350.PoseDataAnswer:
    rng = np.random.default_rng(seed)
    ts = 1_234_500
    refl = tuple(
        nav350.Reflector(
            (int(rng.integers(-20000, 20000)), int(rng.integers(-20000, 20000))),
            (int(rng.integers(500, 30000)), int(rng.integers(0, 360000))),
            nav350.ReflectorOptData(k, 10 + k, 1, 2, 100, ts, 80, 5, 1000, 100 * k, 100 * k + 4),
        )
        for k in range(3)
    )
    return nav350.PoseDataAnswer(
        pose=nav350.PoseData(12345, -6789, 45000),
        pose_opt=nav350.PoseOptData(1, ts + 67, 12, 1, 0, 3),
        landmarks=nav350.LandmarkData(1, refl),
        dist=nav350.Channel(
            "DIST1", 1.0, 0.0, 0, 250, ts, rng.integers(500, 60000, 1440).astype(np.uint32)
        ),
        rssi=nav350.Channel(
            "RSSI1", 1.0, 0.0, 0, 250, ts, rng.integers(0, 65535, 1440).astype(np.uint32)
        ),
    )


def _time(fn: Any, runs: int) -> np.ndarray:
    out = np.empty(runs)
    for i in range(runs):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out * 1e3


def run(quick: bool = False) -> dict[str, Any]:
    runs = 300 if quick else 3000
    ans = sample_answer()
    res: dict[str, Any] = {"runs": runs, "points": 1440, "dialects": {}}
    dialects: tuple[nav350.Dialect, ...] = ("A", "B")
    for d in dialects:
        raw = nav350.encode(ans, d)
        tel = nav350.frame_one(raw)
        assert nav350.decode(tel) == ans
        for _ in range(20):  # warm caches and numpy dispatch
            nav350.decode(tel)
        dec = _time(lambda t=tel: nav350.decode(t), runs)
        full = _time(lambda t=tel: nav350.to_scan(nav350.decode(t)), runs)  # type: ignore[arg-type]
        frm = _time(lambda r=raw, d=d: nav350.Framer(d).feed(r), runs)
        enc = _time(lambda d=d: nav350.encode(ans, d), max(runs // 3, 50))
        res["dialects"][d] = {
            "bytes": len(raw),
            "decode_median_ms": float(np.median(dec)),
            "decode_p99_ms": float(np.percentile(dec, 99)),
            "decode_to_scan_median_ms": float(np.median(full)),
            "decode_to_scan_p99_ms": float(np.percentile(full, 99)),
            "frame_median_ms": float(np.median(frm)),
            "encode_median_ms": float(np.median(enc)),
            "target_ms": TARGET_MS[d],
            "meets_target": bool(np.median(dec) <= TARGET_MS[d]),
        }
    return res


def table(result: dict[str, Any]) -> str:
    lines = [
        f"codec: 1440-point mNPOSGetData answer, {result['runs']} runs",
        f"{'dialect':<8}{'bytes':>7}{'decode med':>12}{'p99':>8}{'+to_scan med':>14}"
        f"{'p99':>8}{'frame med':>11}{'encode med':>12}{'target':>8}",
    ]
    for d, r in result["dialects"].items():
        lines.append(
            f"CoLa {d:<3}{r['bytes']:>7}{r['decode_median_ms']:>10.3f}ms"
            f"{r['decode_p99_ms']:>6.3f}ms{r['decode_to_scan_median_ms']:>12.3f}ms"
            f"{r['decode_to_scan_p99_ms']:>6.3f}ms{r['frame_median_ms']:>9.3f}ms"
            f"{r['encode_median_ms']:>10.3f}ms{'ok' if r['meets_target'] else 'MISS':>8}"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    print(table(run()))
