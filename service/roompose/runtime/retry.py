"""The one reconnect / restart delay: capped exponential backoff with jitter.

Every retry loop of the service (sensor sessions, a crashed session task, MQTT connections)
waits ``Backoff.delay(attempt)``: the ceiling doubles per failed attempt up to ``cap_s`` and
the delay is drawn from ``[ceiling / 2, ceiling]``, so many clients that failed together do
not come back together, and none retries faster than half the ceiling.
"""

from __future__ import annotations

import random
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Backoff:
    base_s: float
    cap_s: float

    def ceiling(self, attempt: int) -> float:
        """Longest delay after ``attempt`` failures (0 = the first retry)."""
        return min(self.cap_s, self.base_s * (2.0 ** min(attempt, 30)))

    def delay(self, attempt: int, rng: random.Random | None = None) -> float:
        """Seconds to wait before the next try, jittered in ``[ceiling / 2, ceiling]``."""
        u = (rng or _RNG).random()
        return self.ceiling(attempt) * (0.5 + 0.5 * u)


_RNG = random.Random()
