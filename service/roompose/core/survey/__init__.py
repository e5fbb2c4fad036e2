"""Phase 1 of the paper: the offline survey that turns an exploratory data set into the
reference room (pure; no I/O). One module per phase, run in order by :mod:`.pipeline`:

1. :mod:`.sequential` — *initial alignment from the standard orientation*: the first usable
   frame is turned so its walls are axis-aligned; each following frame is found by a small
   brute-force search around the constant-velocity prediction, then polished, against the
   reference rebuilt from the frames aligned so far every few frames.
2. :mod:`.realign` — *iterative re-alignment*: every frame is re-aligned to the reference of
   all frames (``passes``), each frame de-skewed with the velocity its neighbours imply.
3. :mod:`.aggregate` — *statistical aggregation*: all returns in the room frame are thinned
   to a one-cell-wide boundary skeleton; per skeleton cell the robust centre and spread
   become the ``points`` [x, y, sigma]; cells seen in too few frames are dropped.
4. :mod:`.standard` — *standard orientation*: room centre at the origin, walls axis-aligned,
   the marker wall at the bottom.
5. :mod:`.landmarks` — *corners and marker landmarks*: consistent corners label every
   curvature peak, the corner MLP is trained on them, closed corner chains become walls.

:mod:`.frames` prepares the usable frames; poses, twists and transforms come from
``core.geom``, the de-skew from ``core.deskew``.
"""

from roompose.core.survey.aggregate import aggregate
from roompose.core.survey.pipeline import SurveyProgress, SurveyResult, build_reference_room, survey
from roompose.core.survey.stage import STAGES, Stage

__all__ = [
    "STAGES",
    "Stage",
    "SurveyProgress",
    "SurveyResult",
    "aggregate",
    "build_reference_room",
    "survey",
]
