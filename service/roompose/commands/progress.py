"""A one-line progress display on stderr for long commands: only on a terminal.

Piped or redirected output stays exactly the command's result (and its final summary line),
so scripts and logs are not filled with carriage returns.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

#: Redraw at most this often (seconds): a terminal cannot show more, and it costs nothing.
EVERY_S = 0.5


class Progress:
    def __init__(self, stream: TextIO | None = None, *, enabled: bool | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.started = time.monotonic()
        self._last = -float("inf")
        self._width = 0

    def elapsed(self) -> float:
        return time.monotonic() - self.started

    def update(self, text: str, *, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._last < EVERY_S:
            return
        self._last = now
        pad = max(0, self._width - len(text))
        self._width = len(text)
        self.stream.write("\r" + text + " " * pad)
        self.stream.flush()

    def done(self) -> None:
        """End the progress line so the summary starts on its own line."""
        if self.enabled and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0
