"""Zenoh sessions for a run, configured as the services configure theirs
(``lockstep/src/network.rs``): peer mode, multicast scouting off, gossip on with the same
one-sided autoconnect, explicit endpoints. A client connects to the time-master's endpoint and
listens on a free loopback port; gossip then connects it directly to the other peers, which is
what routes data between peers (peers do not forward for each other).

A secured run (``lockstep/src/access.rs``) takes the credentials folder of one identity, made by
``skidsim credentials DIR``: ``DIR/injector`` may inject, ``DIR/observer`` may only read, and a
federate uses the folder of its participant name. With credentials every endpoint is TLS with
client certificates (``tcp/`` is read as ``tls/``), and the run's access control applies to
what this peer receives too, as on every peer."""

from __future__ import annotations

import json
import os
import time
from typing import Any, Iterable, Optional, Sequence, Union

import zenoh

from .errors import RunNotFound

__all__ = ["zenoh_config", "open_session", "secure_settings", "query_until_answered",
           "undeclare_all", "Endpoints"]

Endpoints = Union[str, Sequence[str]]


def _list(endpoints: Endpoints) -> list[str]:
    if isinstance(endpoints, str):
        return [e for e in endpoints.split(",") if e]
    return list(endpoints)


def _tls(endpoint: str) -> str:
    return "tls/" + endpoint[4:] if endpoint.startswith("tcp/") else endpoint


def secure_settings(credentials: Union[str, "os.PathLike[str]"]) -> list[tuple[str, str]]:
    """The Zenoh settings (key, JSON5 value) of a secured peer with the identity in the folder
    ``credentials``: mutual TLS with its certificate, names not checked against addresses (peers
    are told apart by their certificate's common name; gossip connects them by addresses no
    certificate could list), and the run's access control from the folder."""
    folder = os.path.abspath(os.path.expanduser(os.fspath(credentials)))
    for name in ("ca.pem", "cert.pem", "key.pem", "access.json5"):
        if not os.path.isfile(os.path.join(folder, name)):
            raise FileNotFoundError(
                f"{folder} has no {name}: make credentials with `skidsim credentials DIR` and "
                "give the folder of one identity (DIR/injector, DIR/observer, DIR/<federate>)"
            )
    with open(os.path.join(folder, "access.json5"), encoding="utf-8") as f:
        access = f.read()

    def path(name: str) -> str:
        return json.dumps(os.path.join(folder, name))

    tls = "transport/link/tls/"
    return [
        (tls + "root_ca_certificate", path("ca.pem")),
        (tls + "listen_certificate", path("cert.pem")),
        (tls + "listen_private_key", path("key.pem")),
        (tls + "connect_certificate", path("cert.pem")),
        (tls + "connect_private_key", path("key.pem")),
        (tls + "enable_mtls", "true"),
        (tls + "verify_name_on_connect", "false"),
        ("access_control", access),
    ]


def zenoh_config(
    connect: Endpoints,
    listen: Endpoints = ("tcp/127.0.0.1:0",),
    *,
    lowlatency: bool = False,
    config_file: Optional[str] = None,
    credentials: Optional[Union[str, "os.PathLike[str]"]] = None,
    mode: str = "peer",
) -> zenoh.Config:
    """The Zenoh configuration of a skidsim peer, or of a client of a router.

    Args:
        connect: endpoint(s) to connect to, usually the time-master's ``tcp/127.0.0.1:PORT``
            (with ``mode="client"``: a router of the run, docs/hosts.md).
        listen: endpoint(s) to listen on (port 0: any free port), so gossip can connect the
            other peers to this one (a client listens nowhere).
        lowlatency: Zenoh's low-latency transport; every peer of the run must agree.
        config_file: a Zenoh JSON5 file to start from.
        credentials: for a secured run, the folder of this client's identity
            (:func:`secure_settings`); its endpoints are then TLS.
        mode: ``"peer"`` (gossip connects it directly to the run's peers) or ``"client"``
            (everything through the router it connects to, as the services behind a router:
            ``--zenoh-mode client``).
    """
    if mode not in ("peer", "client"):
        raise ValueError(f"mode {mode!r}: give 'peer' or 'client'")
    config = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    connect, listen = _list(connect), _list(listen)
    if credentials is not None:
        connect, listen = [_tls(e) for e in connect], [_tls(e) for e in listen]
    peer = mode == "peer"
    settings = [
        ("mode", json.dumps(mode)),
        ("scouting/multicast/enabled", "false"),
        ("scouting/gossip/enabled", json.dumps(peer)),
        ("listen/endpoints", json.dumps(listen if peer else [])),
        ("connect/endpoints", json.dumps(connect)),
        ("connect/retry", "{period_init_ms: 20, period_max_ms: 500, period_increase_factor: 2}"),
    ]
    if peer:
        settings.append((
            "scouting/gossip/autoconnect_strategy",
            '{peer: {to_router: "always", to_peer: "greater-zid"}}',
        ))
    else:
        # Zenoh's client tries its router once at open by default: wait for it, as the services do.
        settings.append(("connect/timeout_ms", "30000"))
    if lowlatency:
        settings += [
            ("transport/unicast/lowlatency", "true"),
            ("transport/unicast/qos/enabled", "false"),
        ]
    if credentials is not None:
        settings += secure_settings(credentials)
    for key, value in settings:
        config.insert_json5(key, value)
    return config


def open_session(
    connect: Endpoints,
    listen: Endpoints = ("tcp/127.0.0.1:0",),
    *,
    lowlatency: bool = False,
    config_file: Optional[str] = None,
    credentials: Optional[Union[str, "os.PathLike[str]"]] = None,
    mode: str = "peer",
) -> zenoh.Session:
    """Opens a Zenoh session configured by :func:`zenoh_config`."""
    return zenoh.open(
        zenoh_config(
            connect, listen, lowlatency=lowlatency, config_file=config_file,
            credentials=credentials, mode=mode,
        )
    )


def query_until_answered(session: zenoh.Session, key: str, *, run: str, timeout: float,
                         payload: Optional[bytes] = None, tick: float = 0.02) -> bytes:
    """Queries ``key`` until a reply arrives and returns its payload; a query that nobody
    answered is repeated (the queryable may not be reachable yet) until ``timeout`` s. No skidsim
    service replies with an error, so an error reply is Zenoh's own (its query timed out, e.g.
    while routes form at the start of a busy run) and the query is repeated too.

    Raises:
        RunNotFound: nobody answered within ``timeout`` s.
    """
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        for reply in session.get(key, payload=payload, timeout=max(0.05, min(0.5, left))):
            if reply.ok is not None:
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
