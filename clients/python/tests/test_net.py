"""The Zenoh settings of a client session: a peer of the run's mesh, or a client of a router
(docs/hosts.md), as the services' ``--zenoh-mode``."""

from __future__ import annotations

import json

import pytest

from skidsim.net import zenoh_config


def setting(config, key: str):
    return json.loads(config.get_json(key))


def test_a_peer_listens_and_gossips():
    config = zenoh_config("tcp/127.0.0.1:7447")
    assert setting(config, "mode") == "peer"
    assert setting(config, "scouting/gossip/enabled") is True
    assert setting(config, "listen/endpoints") == ["tcp/127.0.0.1:0"]


def test_a_client_of_a_router_listens_nowhere_and_waits_for_its_router():
    config = zenoh_config("tcp/10.0.1.1:7447", mode="client")
    assert setting(config, "mode") == "client"
    assert setting(config, "scouting/gossip/enabled") is False
    assert setting(config, "listen/endpoints") == []
    assert setting(config, "connect/endpoints") == ["tcp/10.0.1.1:7447"]
    assert setting(config, "connect/timeout_ms") == 30000


def test_another_mode_is_refused():
    with pytest.raises(ValueError, match="router"):
        zenoh_config("tcp/127.0.0.1:7447", mode="router")
