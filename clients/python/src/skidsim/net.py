"""Zenoh sessions for a run, configured as the services configure theirs
(``lockstep/src/network.rs``): peer mode, multicast scouting off, gossip on with the same
one-sided autoconnect, explicit endpoints. A client connects to the time-master's endpoint and
listens on a free loopback port; gossip then connects it directly to the other peers, which is
what routes data between peers (peers do not forward for each other)."""

from __future__ import annotations

import json
import time
from typing import Any, Callable, Iterable, Optional, Sequence, Union

import zenoh

from .errors import RunNotFound, SkidsimError

__all__ = ["zenoh_config", "open_session", "query_until_answered", "undeclare_all", "Endpoints"]

Endpoints = Union[str, Sequence[str]]


def _list(endpoints: Endpoints) -> list[str]:
    if isinstance(endpoints, str):
        return [e for e in endpoints.split(",") if e]
    return list(endpoints)


def zenoh_config(
    connect: Endpoints,
    listen: Endpoints = ("tcp/127.0.0.1:0",),
    *,
    lowlatency: bool = False,
    config_file: Optional[str] = None,
) -> zenoh.Config:
    """The Zenoh configuration of a skidsim peer.

    Args:
        connect: endpoint(s) to connect to, usually the time-master's ``tcp/127.0.0.1:PORT``.
        listen: endpoint(s) to listen on (port 0: any free port), so gossip can connect the
            other peers to this one.
        lowlatency: Zenoh's low-latency transport; every peer of the run must agree.
        config_file: a Zenoh JSON5 file to start from (access control, TLS).
    """
    config = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    settings = [
        ("mode", '"peer"'),
        ("scouting/multicast/enabled", "false"),
        ("scouting/gossip/enabled", "true"),
        (
            "scouting/gossip/autoconnect_strategy",
            '{peer: {to_router: "always", to_peer: "greater-zid"}}',
        ),
        ("listen/endpoints", json.dumps(_list(listen))),
        ("connect/endpoints", json.dumps(_list(connect))),
        ("connect/retry", "{period_init_ms: 20, period_max_ms: 500, period_increase_factor: 2}"),
    ]
    if lowlatency:
        settings += [
            ("transport/unicast/lowlatency", "true"),
            ("transport/unicast/qos/enabled", "false"),
        ]
    for key, value in settings:
        config.insert_json5(key, value)
    return config


def open_session(
    connect: Endpoints,
    listen: Endpoints = ("tcp/127.0.0.1:0",),
    *,
    lowlatency: bool = False,
    config_file: Optional[str] = None,
) -> zenoh.Session:
    """Opens a Zenoh session configured by :func:`zenoh_config`."""
    return zenoh.open(
        zenoh_config(connect, listen, lowlatency=lowlatency, config_file=config_file)
    )


def query_until_answered(session: zenoh.Session, key: str, *, run: str, timeout: float,
                         payload: Optional[bytes] = None,
                         refused: Callable[[str], SkidsimError] = SkidsimError,
                         tick: float = 0.02) -> bytes:
    """Queries ``key`` until a reply arrives and returns its payload; a query that nobody
    answered is repeated (the queryable may not be reachable yet) until ``timeout`` s.

    Raises:
        ``refused(text)``: the reply is an error reply.
        RunNotFound: nobody answered within ``timeout`` s.
    """
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        for reply in session.get(key, payload=payload, timeout=max(0.05, min(0.5, left))):
            if reply.ok is None:
                err = reply.err
                raise refused(err.payload.to_string() if err is not None else "error reply")
            return bytes(reply.ok.payload.to_bytes())
        if time.monotonic() >= deadline:
            raise RunNotFound(
                f"no time-master of run `{run}` answered on {key} within {timeout} s "
                "(is it running, with the same run id and endpoint?)"
            )
        # Nobody answered at once (no route yet): ask again shortly, not in a tight loop.
        time.sleep(tick)


def undeclare_all(entities: Iterable[Any]) -> None:
    """Undeclares subscribers, publishers and tokens; one already gone (the session closed) is
    no error."""
    for e in entities:
        try:
            e.undeclare()
        except Exception:  # noqa: BLE001 - closing twice or after the session
            pass
