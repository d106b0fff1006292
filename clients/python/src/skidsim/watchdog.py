"""The component runner's watchdog on its calls into a component (docs/components.md, "A call
that does not return").

A component's process sends its heartbeats from a thread of their own, so a call that never
returns (an FMU blocked in its native ``doStep``, a loop that does not end) leaves it alive
to the time-master while the run waits for its output; the time-master's stall rule then takes
the run back to a checkpoint that the blocked call never lets the component reach. The
watchdog ends such a call instead: a call watched for longer than the component's limit has
the runner report it (naming the component, the step and the call) and end its process, which
nothing short of that can interrupt in native code.
"""

from __future__ import annotations

import threading
import time
from typing import Any, Callable, Optional, Tuple

__all__ = ["Watchdog"]


class Watchdog:
    """Calls ``expired(*about)`` from a thread of its own once a call that :meth:`start` named
    ``about`` has run for longer than ``limit`` seconds without :meth:`stop`; it watches no
    more calls after that. A start and a stop are two attribute writes (the thread polls), so
    that watching every step costs next to nothing."""

    def __init__(self, limit: float, expired: Callable[..., None]) -> None:
        self.limit = limit
        self._expired = expired
        #: The call watched: (when it started, what it is), or None.
        self._call: Optional[Tuple[float, Tuple[Any, ...]]] = None
        threading.Thread(target=self._watch, name="skidsim-watchdog", daemon=True).start()

    def start(self, *about: Any) -> None:
        self._call = (time.monotonic(), about)

    def stop(self) -> None:
        self._call = None

    def _watch(self) -> None:
        poll = min(0.1, self.limit / 4)
        while True:
            time.sleep(poll)
            call = self._call
            if call is not None and time.monotonic() - call[0] > self.limit \
                    and self._call is call:
                self._expired(*call[1])
                return
