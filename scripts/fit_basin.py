"""How far the tracking fit's answer depends on where it starts, on the shared CARMEN logs.

Each odd scan of a log is fitted to the benchmark's map (the even scans at their logged
poses, ``roompose bench --only realdata``'s protocol) by the default localizer's Gauss–Newton
fit alone, with no prior, from its logged pose and from that pose moved by random offsets of
3 and 6 cm (and 1° and 2° in heading), at the start scale the tracker would use for such a
prediction. A fit that reached one optimum whatever its start would give the same error from
every start; the medians show how far the start carries into the answer. The error from the
logged pose itself is no floor: a fit that stops near its start looks good from there.

Usage (from the repository's root): ``python scripts/fit_basin.py [LOG ...]`` (default: every
log in ``shared/data/carmen``). Prints per log and start: median / p95 mm, and the share of
fits that converged.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from roompose.benchmarks import realdata as rd
from roompose.core.align import gn
from roompose.core.localizer_options import LocalizerOptions
from roompose.core.mapping import map_from_poses
from roompose.core.methods import make_localizer
from roompose.core.prefilter import prefilter

OFFSETS_M = (0.0, 0.03, 0.06)
HEADING_PER_M = math.radians(1.0) / 0.03  # 1° of heading offset per 3 cm
SEED = 1


def main(names: list[str]) -> None:
    fit_options = gn.FitOptions(sigma_range=LocalizerOptions().sensor.sigma_range)
    tracking = LocalizerOptions().tracking
    for path in rd.carmen_logs():
        name = rd.log_name(path)
        if names and name not in names:
            continue
        log = rd.load_log(path)
        room = map_from_poses(log.scans[0::2], log.poses[0::2], name)
        field = make_localizer(room, "default").field  # type: ignore[attr-defined]
        rng = np.random.default_rng(SEED)
        errors: dict[float, list[float]] = {o: [] for o in OFFSETS_M}
        converged: dict[float, int] = dict.fromkeys(OFFSETS_M, 0)
        for scan, pose in zip(log.scans[1::2], log.poses[1::2], strict=True):
            fp = prefilter(scan)
            truth = pose.as_array()
            unit = rng.normal(0.0, 1.0, 3)
            for off in OFFSETS_M:
                start = truth + np.array([unit[0] * off, unit[1] * off, unit[2] * off * HEADING_PER_M])
                scale = max(tracking.track_scale, tracking.track_scale_sigmas * off)
                res = gn.fit(field, fp.xy, start, fit_options, scale_start=scale, ranges=fp.ranges)
                errors[off].append(math.hypot(*(res.pose[:2] - truth[:2])))
                converged[off] += bool(res.converged)
        cells = [f"from {100 * o:.0f} cm off: {1000 * np.median(e):.1f} / {1000 * np.percentile(e, 95):.0f} mm, "
                 f"{100 * converged[o] / len(e):.0f} % converged" for o, e in errors.items()]
        print(f"{name:13s} " + " | ".join(cells).replace("from 0 cm off", "from the logged pose"))


if __name__ == "__main__":
    main(sys.argv[1:])
