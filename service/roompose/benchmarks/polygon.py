"""Room validation cost: the self-intersection sweep (``roompose.core.polycross``) on simple
polygons of 5 000 vertices (the per-polygon limit) and 50 000, on two shapes — a random
star (short edges, few active at once) and a comb whose every edge spans the full width
(all edges active at once: the case that made any pruned all-pairs test quadratic)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from roompose.core.polycross import first_proper_crossing
from roompose.core.types import FloatArray


def star(n: int, seed: int = 0) -> FloatArray:
    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = rng.uniform(20, 50, n)
    return np.column_stack([r * np.cos(ang), r * np.sin(ang)])


def comb(n: int) -> FloatArray:
    k = (n - 3) // 2
    ys = np.arange(k, dtype=np.float64) * 0.01
    teeth = np.empty((2 * k, 2))
    teeth[0::2] = np.column_stack([np.full(k, 100.0), ys])
    teeth[1::2] = np.column_stack([np.full(k, 1.0), ys + 0.005])
    return np.vstack([[[0.0, -1.0], [100.0, -1.0]], teeth, [[0.0, k * 0.01 + 1.0]]])


def run(quick: bool = False) -> dict[str, Any]:
    sizes = (5_000,) if quick else (5_000, 50_000)
    runs = 1 if quick else 3
    res: dict[str, Any] = {"runs": runs, "cases": []}
    for n in sizes:
        for shape, poly in (("star", star(n)), ("comb", comb(n))):
            times = []
            for _ in range(runs):
                t0 = time.perf_counter()
                hit = first_proper_crossing(poly)
                times.append(time.perf_counter() - t0)
            assert hit is None, f"the {shape} is simple"
            res["cases"].append(
                {"shape": shape, "vertices": len(poly), "median_s": float(np.median(times)),
                 "max_s": float(np.max(times))}
            )
    return res


def table(result: dict[str, Any]) -> str:
    lines = [
        f"polygon self-intersection sweep, {result['runs']} runs each",
        f"{'shape':<8}{'vertices':>10}{'median':>10}{'max':>10}",
    ]
    for c in result["cases"]:
        lines.append(
            f"{c['shape']:<8}{c['vertices']:>10}{c['median_s']:>9.3f}s{c['max_s']:>9.3f}s"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    print(table(run()))
