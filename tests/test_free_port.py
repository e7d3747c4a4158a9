"""common.zenoh_config.free_tcp_port: the port stays ours until zenoh listens on it."""

from __future__ import annotations

import socket

import zenoh

from common.zenoh_config import ZenohSettings, free_tcp_port


def test_the_port_is_handed_to_no_other_bind() -> None:
    port = free_tcp_port()
    taken = set()
    for _ in range(500):  # the kernel's own picks for port 0: never ours
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            taken.add(s.getsockname()[1])
    assert port not in taken
    with socket.socket() as s:  # and a plain bind of it fails
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            pass
        else:
            raise AssertionError(f"port {port} was bound by another socket")


def test_a_zenoh_session_listens_on_it_and_is_reached() -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    listener = ZenohSettings(mode="peer", listen=(endpoint,), gossip=False)
    with zenoh.open(listener.to_config()) as world:
        client = ZenohSettings(mode="client", connect=(endpoint,), gossip=False)
        with zenoh.open(client.to_config()) as robot:
            assert str(world.info.zid()) in {str(z) for z in robot.info.routers_zid()} | {
                str(z) for z in robot.info.peers_zid()
            }
