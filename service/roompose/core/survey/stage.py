"""The survey's stages, in the order they run (progress reports and the build's status)."""

from __future__ import annotations

from typing import Literal, get_args

Stage = Literal["aligning", "realigning", "aggregating", "labelling", "training", "done"]
#: Every stage in order: a stage's index is its share of the progress bar.
STAGES: tuple[Stage, ...] = get_args(Stage)
