"""The one Zenoh config of piezolab, built from :class:`services.settings.Settings`.

Embedded default (DESIGN.md): **peer** mode on loopback. Every process listens on the
stack's well-known port if it is still free (the first one to start becomes the
rendezvous point) and on an ephemeral loopback port, connects to the well-known port,
and learns the other peers through gossip scouting, so the peers form a full mesh
without any of them listening beyond loopback. Multicast scouting stays off: it would
reach the whole LAN.

Several hosts: ``zenoh_mode = "client"`` with ``zenoh_connect = ["tcp/<router>:7447"]``
and a router (``zenoh_mode = "router"``, or ``zenohd``). TLS and access control are
Zenoh config keys (``transport/link/tls/...``, ``access_control``): put them in a JSON5
file named by ``zenoh_config``; the keys this module sets (mode, endpoints, scouting)
are applied over that file. So are the bus credentials (``bus_auth``, services/bus/auth.py):
by default only sessions that present the stack's user and password join.
"""

from __future__ import annotations

import json

import zenoh

from services.bus.auth import bus_credentials
from services.settings import Settings


def zenoh_config(settings: Settings, *, listen: bool | None = None) -> zenoh.Config:
    """Build the Zenoh config for one process.

    ``listen=False`` makes a pure client of the bus (tools, tests) that does not try to
    take the well-known port; by default peers and routers listen.
    """
    config = zenoh.Config.from_file(str(settings.zenoh_config)) if settings.zenoh_config else zenoh.Config()
    host = "127.0.0.1" if settings.bind in ("0.0.0.0", "::") and settings.zenoh_mode == "peer" else settings.bind
    well_known = f"tcp/{host}:{settings.zenoh_port}"
    connect = [well_known, *settings.zenoh_connect]
    mode = settings.zenoh_mode
    listen = (mode != "client") if listen is None else listen

    if mode == "peer":
        listen_endpoints = [well_known, f"tcp/{host}:0"] if listen else [f"tcp/{host}:0"]
    elif mode == "router":
        listen_endpoints = [well_known]
        connect = list(settings.zenoh_connect)
    else:  # client
        listen_endpoints = []
        connect = list(settings.zenoh_connect) or [well_known]

    _insert(config, "mode", mode)
    _insert(config, "listen/endpoints", listen_endpoints)
    # A peer that finds the well-known port taken simply joins the peer that has it.
    _insert(config, "listen/exit_on_failure", mode == "router")
    _insert(config, "connect/endpoints", connect)
    _insert(config, "connect/exit_on_failure", False)
    _insert(config, "connect/timeout_ms", 0)
    _insert(config, "scouting/multicast/enabled", False)
    _insert(config, "scouting/gossip/enabled", mode != "client")
    # Of two peers that learn of each other by gossip only the one with the greater Zenoh id
    # connects. With both dialling at once ("always", Zenoh's default) the two transports are
    # merged, and with user/password authentication that merge is refused (zenoh issue
    # #2577): the pair then never gets a link, and in peer-to-peer routing nothing passes
    # between them. It left the backend of about one stack in six unable to query its stage.
    _insert(config, "scouting/gossip/autoconnect_strategy", {"peer": {"to_router": "always", "to_peer": "greater-zid"}})
    if settings.bus_auth == "usrpwd":
        # Every session presents the stack's credentials and checks its peers' against the
        # same dictionary: a session without them cannot open a transport to any of ours.
        user, password, dictionary = bus_credentials(settings)
        _insert(config, "transport/auth/usrpwd", {"user": user, "password": password,
                                                   "dictionary_file": str(dictionary)})
    return config


def open_session(settings: Settings, *, listen: bool | None = None) -> zenoh.Session:
    """Open a Zenoh session with :func:`zenoh_config`."""
    return zenoh.open(zenoh_config(settings, listen=listen))


def _insert(config: zenoh.Config, key: str, value: object) -> None:
    config.insert_json5(key, json.dumps(value))
