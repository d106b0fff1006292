"""Key expressions: everything of a run lives under ``skidsim/<run-id>/`` (as
``lockstep/src/keys.rs``), so runs never see each other."""

from __future__ import annotations

import re
from typing import Tuple

from .wire import MASTER_NAME, Topic

__all__ = ["Keys", "check_name"]

_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_name(name: str, what: str = "run id") -> str:
    """Returns ``name`` if it can be one key chunk (1 to 64 of A-Z, a-z, 0-9, '-', '_'), else
    raises ValueError."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(
            f"{what} {name!r} is not allowed: use 1 to 64 characters of A-Z, a-z, 0-9, '-' and '_'"
        )
    return name


class Keys:
    """The keys of one run."""

    def __init__(self, run: str) -> None:
        self.run = check_name(run)
        self._base = f"skidsim/{run}/"

    def data(self, topic: "Topic | str") -> str:
        """Samples of a topic: ``skidsim/<run>/data/<topic>``."""
        return f"{self._base}data/{Topic(topic).value}"

    @property
    def join(self) -> str:
        """Queryable: join the run (bincode ``JoinRequest`` → ``JoinReply``)."""
        return f"{self._base}ctl/join"

    @property
    def ready(self) -> str:
        """Queryable: report readiness at the barrier (``()`` → ``Result<(), String>``)."""
        return f"{self._base}ctl/ready"

    @property
    def grant(self) -> str:
        """The time-master's ``MasterMessage``s."""
        return f"{self._base}ctl/grant"

    def progress(self, name: str) -> str:
        """A participant's ``Progress`` (also its heartbeat)."""
        return f"{self._base}ctl/progress/{name}"

    @property
    def progress_all(self) -> str:
        return f"{self._base}ctl/progress/*"

    @property
    def inject(self) -> str:
        """Queryable on the time-master: submit an event (JSON)."""
        return f"{self._base}inject"

    @property
    def status(self) -> str:
        """Queryable on the time-master: the run's phase, progress and event log (JSON)."""
        return f"{self._base}status"

    def checkpoint(self, name: str) -> str:
        """A participant's ``Snapshot``s at checkpoints, for the time-master's store."""
        return f"{self._base}ctl/checkpoint/{name}"

    @property
    def checkpoint_all(self) -> str:
        return f"{self._base}ctl/checkpoint/*"

    def alive(self, name: str, instance: int) -> str:
        """Liveliness token of a live participant's instance:
        ``skidsim/<run>/alive/<name>/<instance as 16 lowercase hex digits>`` (a replacement has
        the same name and another instance, so the end of the one is not taken for the end of
        the other)."""
        if isinstance(instance, bool) or not isinstance(instance, int) or not 0 <= instance < 1 << 64:
            raise ValueError(f"instance {instance!r} must be an integer in [0, 2^64)")
        return f"{self._base}alive/{name}/{instance:016x}"

    def alive_of(self, name: str) -> str:
        """The tokens of every instance of ``name``."""
        return f"{self._base}alive/{name}/*"

    @property
    def alive_all(self) -> str:
        return f"{self._base}alive/*/*"

    @property
    def master_alive(self) -> str:
        """The time-master's tokens (any instance): its going away ends the run."""
        return self.alive_of(MASTER_NAME)

    @staticmethod
    def parse_alive(key: str) -> Tuple[str, int]:
        """The name and instance in a key of :attr:`alive_all`; ValueError for another key."""
        parts = str(key).rsplit("/", 2)
        if len(parts) != 3 or not re.fullmatch(r"[0-9a-f]{1,16}", parts[2]):
            raise ValueError(f"{key!r} is not a liveliness key alive/<name>/<instance in hex>")
        return parts[1], int(parts[2], 16)

    @staticmethod
    def last_chunk(key: str) -> str:
        """The participant name in a key of :attr:`progress_all` or :attr:`checkpoint_all`."""
        return str(key).rsplit("/", 1)[-1]
