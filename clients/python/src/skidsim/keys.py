"""Key expressions: everything of a run lives under ``skidsim/<run-id>/``, so runs never see each
other; made by ``protocol/src/keys.rs`` through the native module."""

from __future__ import annotations

from typing import Tuple

from . import _native
from .wire import MASTER_NAME, Topic

__all__ = ["Keys", "check_name"]


def check_name(name: str, what: str = "run id") -> str:
    """Returns ``name`` if it can be one key chunk (1 to 64 of A-Z, a-z, 0-9, '-', '_': the rule
    of a run id in ``protocol/src/keys.rs``), else raises ValueError."""
    if not isinstance(name, str) or not _native.is_key_chunk(name):
        raise ValueError(
            f"{what} {name!r} is not allowed: use 1 to 64 characters of A-Z, a-z, 0-9, '-' and '_'"
        )
    return name


class Keys:
    """The keys of one run (``skidsim_protocol::keys::Keys``, through the binding)."""

    def __init__(self, run: str) -> None:
        self.run = check_name(run)
        self._keys = _native.Keys(run)

    def data(self, topic: "Topic | str") -> str:
        """Samples of a topic: ``skidsim/<run>/data/<topic>``."""
        return str(self._keys.data(Topic(topic).value))

    @property
    def join(self) -> str:
        """Queryable: join the run (bincode ``JoinRequest`` → ``JoinReply``)."""
        return str(self._keys.join())

    @property
    def ready(self) -> str:
        """Queryable: report readiness at the barrier (``()`` → ``Result<(), String>``)."""
        return str(self._keys.ready())

    @property
    def grant(self) -> str:
        """The time-master's ``MasterMessage``s."""
        return str(self._keys.grant())

    def progress(self, name: str) -> str:
        """A participant's ``Progress`` (also its heartbeat)."""
        return str(self._keys.progress(name))

    @property
    def progress_all(self) -> str:
        return str(self._keys.progress_all())

    @property
    def inject(self) -> str:
        """Queryable on the time-master: submit an event (JSON)."""
        return str(self._keys.inject())

    @property
    def status(self) -> str:
        """Queryable on the time-master: the run's phase, progress and event log (JSON)."""
        return str(self._keys.status())

    def checkpoint(self, name: str) -> str:
        """A participant's ``Snapshot``s at checkpoints, for the time-master's store."""
        return str(self._keys.checkpoint(name))

    @property
    def checkpoint_all(self) -> str:
        return str(self._keys.checkpoint_all())

    def alive(self, name: str, instance: int) -> str:
        """Liveliness token of a live participant's instance:
        ``skidsim/<run>/alive/<name>/<instance as 16 lowercase hex digits>`` (a replacement has
        the same name and another instance, so the end of the one is not taken for the end of
        the other)."""
        if isinstance(instance, bool) or not isinstance(instance, int) or not 0 <= instance < 1 << 64:
            raise ValueError(f"instance {instance!r} must be an integer in [0, 2^64)")
        return str(self._keys.alive(name, instance))

    def alive_of(self, name: str) -> str:
        """The tokens of every instance of ``name``."""
        return str(self._keys.alive_of(name))

    @property
    def alive_all(self) -> str:
        return str(self._keys.alive_all())

    @property
    def master_alive(self) -> str:
        """The time-master's tokens (any instance): its going away ends the run."""
        return self.alive_of(MASTER_NAME)

    @staticmethod
    def parse_alive(key: str) -> Tuple[str, int]:
        """The name and instance in a key of :attr:`alive_all`; ValueError for another key."""
        parsed = _native.Keys.parse_alive(str(key))
        if parsed is None:
            raise ValueError(f"{key!r} is not a liveliness key alive/<name>/<instance in hex>")
        return parsed[0], parsed[1]

    @staticmethod
    def last_chunk(key: str) -> str:
        """The participant name in a key of :attr:`progress_all` or :attr:`checkpoint_all`."""
        return str(_native.Keys.last_chunk(str(key)))
