"""Build zenoh session configurations from explicit, validated settings.

Tests and the launcher always use explicit ``tcp/127.0.0.1:<port>`` endpoints with multicast
scouting off (it does not cross docker networks and is noisy on shared machines). Agents
disable gossip too, so twenty robots do not mesh with one another: each talks to the world
(or a router) only.
"""

from __future__ import annotations

import json
import re
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/.+$")

Mode = Literal["peer", "client", "router"]


def check_endpoint(endpoint: str) -> str:
    if not _ENDPOINT.match(endpoint):
        raise ValueError(f"zenoh endpoint {endpoint!r} must look like tcp/127.0.0.1:7447")
    return endpoint


_HELD: list[socket.socket] = []  # the reservations of free_tcp_port, for this process's life


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A port on host that stays ours for an explicit endpoint (runs and tests), race-free.

    Picking a free port and closing it leaves a window in which another bind(0) or an outgoing
    connection can take it. Instead the socket stays bound, not listening, with SO_REUSEADDR,
    for the life of this process: the kernel hands the port to no one else, while the zenoh
    listener we give it to (tokio binds with SO_REUSEADDR as well) can still bind and listen.
    """
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind((host, 0))
    _HELD.append(s)
    return int(s.getsockname()[1])


@dataclass(frozen=True)
class ZenohSettings:
    mode: Mode = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip: bool = True
    config_file: Path | None = None
    extra: dict[str, object] = field(default_factory=dict)  # json5 path -> value, applied last
    # Mutual TLS (secure mode): the CA that signed the router, and this session's own
    # certificate and key, presented to the router, whose access control keys on its CN.
    tls_ca: Path | None = None
    tls_cert: Path | None = None
    tls_key: Path | None = None

    def __post_init__(self) -> None:
        for e in (*self.listen, *self.connect):
            check_endpoint(e)
        tls = (self.tls_ca, self.tls_cert, self.tls_key)
        if any(tls) and not all(tls):
            raise ValueError("TLS needs all three of the CA, the certificate and the key")
        for f in tls:
            if f is not None and not f.is_file():
                raise ValueError(f"TLS file {f} does not exist")

    def to_config(
        self,
    ):  # -> zenoh.Config; zenoh imported here so importing this module stays cheap
        import zenoh

        if self.config_file is not None:
            if not self.config_file.is_file():
                raise ValueError(f"zenoh config file {self.config_file} does not exist")
            conf = zenoh.Config.from_file(str(self.config_file))
        else:
            conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if not self.gossip:
            conf.insert_json5("scouting/gossip/enabled", "false")
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.tls_ca is not None:
            tls = {
                "root_ca_certificate": self.tls_ca,
                "connect_certificate": self.tls_cert,
                "connect_private_key": self.tls_key,
                "enable_mtls": True,
            }
            for name, value in tls.items():
                conf.insert_json5(
                    f"transport/link/tls/{name}",
                    json.dumps(value if isinstance(value, bool) else str(value)),
                )
        for path, value in self.extra.items():
            conf.insert_json5(path, json.dumps(value))
        return conf
