"""Child processes die with their parent.

The worker pool and the survey builder ignore SIGINT/SIGTERM so that the parent decides when
they stop. If the parent is killed hard (SIGKILL, OOM killer) nobody would tell them, and they
would live on as orphans holding memory. On Linux the kernel delivers a signal on the parent's
death (``PR_SET_PDEATHSIG``); elsewhere, and as a backstop for the race where the parent dies
before the call, a daemon thread watches the parent pid.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time

_PR_SET_PDEATHSIG = 1


def die_with_parent(poll_s: float = 1.0) -> None:
    """Call first thing in a child process."""
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(0)
            time.sleep(poll_s)

    if os.getppid() != parent:  # the parent died before we armed anything
        os._exit(0)
    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()
