"""The one Zenoh config of piezolab, built from the settings (:class:`services.config.ServiceSettings`).

Embedded default (DESIGN.md): **peer** mode on loopback. Every process listens on the
stack's well-known port if it is still free (the first one to start becomes the
rendezvous point) and on an ephemeral loopback port, connects to the well-known port,
and learns the other peers through gossip scouting, so the peers form a full mesh
without any of them listening beyond loopback. Multicast scouting stays off: it would
reach the whole LAN.

Several hosts: ``zenoh_mode = "client"`` with ``zenoh_connect = ["tls/<router>:7447"]``
and a router (``zenoh_mode = "router"``, ``piezolab router``). With ``bus_tls_ca`` set the
stack's own endpoints are TLS ones: clients check the router's certificate against that
CA, and a router (or a listening peer) presents ``bus_tls_cert`` / ``bus_tls_key``. The
bus credentials (``bus_auth``, services/bus/auth.py) go into every session, each presenting
its role's user; a router also gets the access-control rules of services/bus/access.py.

Peer mode with ``bus_auth = "auto"`` (the default) and no TLS files given: every link is
mutual TLS, each process presenting its role's certificate from the stack's own CA
(services/bus/certs.py), and every peer applies the same access-control rules to what it
receives, naming each sender by its certificate's common name.
Other Zenoh keys go in a JSON5 file named by ``zenoh_config``; the keys this module sets
(mode, endpoints, scouting, TLS, auth, access control) are applied over that file.
"""

from __future__ import annotations

import json

import zenoh

from services.bus.access import access_control
from services.bus.auth import bus_credentials, dictionary_path
from services.bus.certs import role_certificate
from services.config import ServiceSettings


def zenoh_config(settings: ServiceSettings, *, listen: bool | None = None, role: str = "tool") -> zenoh.Config:
    """Build the Zenoh config for one process of ``role`` (services/bus/auth.py's ROLES).

    ``listen=False`` makes a pure client of the bus (tools, tests) that does not try to
    take the well-known port; by default peers and routers listen.
    """
    config = zenoh.Config.from_file(str(settings.zenoh_config)) if settings.zenoh_config else zenoh.Config()
    for key, value in config_entries(settings, listen=listen, role=role).items():
        config.insert_json5(key, json.dumps(value))
    return config


def config_entries(settings: ServiceSettings, *, listen: bool | None = None, role: str = "tool") -> dict[str, object]:
    """The Zenoh config keys (``a/b/c`` paths) this module sets for one process of ``role``, and their
    values: what :func:`zenoh_config` applies over the ``zenoh_config`` file, and what
    ``piezolab bus-config`` prints for a vendor's process."""
    entries: dict[str, object] = {}
    host = "127.0.0.1" if settings.bind in ("0.0.0.0", "::") and settings.zenoh_mode == "peer" else settings.bind
    scheme = settings.bus_scheme
    well_known = f"{scheme}/{host}:{settings.zenoh_port}"
    connect = [well_known, *settings.zenoh_connect]
    mode = settings.zenoh_mode
    listen = (mode != "client") if listen is None else listen

    if mode == "peer":
        listen_endpoints = [well_known, f"{scheme}/{host}:0"] if listen else [f"{scheme}/{host}:0"]
    elif mode == "router":
        listen_endpoints = [well_known]
        connect = list(settings.zenoh_connect)
    else:  # client
        listen_endpoints = []
        connect = list(settings.zenoh_connect) or [well_known]

    entries["mode"] = mode
    entries["listen/endpoints"] = listen_endpoints
    # A peer that finds the well-known port taken simply joins the peer that has it.
    entries["listen/exit_on_failure"] = mode == "router"
    entries["connect/endpoints"] = connect
    entries["connect/exit_on_failure"] = False
    entries["connect/timeout_ms"] = 0
    entries["scouting/multicast/enabled"] = False
    entries["scouting/gossip/enabled"] = mode != "client"
    # Of two peers that learn of each other by gossip only the one with the greater Zenoh id
    # connects. With both dialling at once ("always", Zenoh's default) the two transports are
    # merged, and with user/password authentication that merge is refused (zenoh issue
    # #2577): the pair then never gets a link, and in peer-to-peer routing nothing passes
    # between them. It left the backend of about one stack in six unable to query its stage.
    entries["scouting/gossip/autoconnect_strategy"] = {"peer": {"to_router": "always", "to_peer": "greater-zid"}}
    if settings.bus_role_certificates:
        # Mutual TLS with a certificate per role (services/bus/certs.py): each end of every link
        # learns the other's role from its certificate, so every peer enforces the roles' rules
        # on what it receives, as a router does for its clients.
        files = role_certificate(settings, role)
        entries["transport/link/tls"] = {
            "root_ca_certificate": str(files.ca), "enable_mtls": True,
            "listen_certificate": str(files.certificate), "listen_private_key": str(files.key),
            "connect_certificate": str(files.certificate), "connect_private_key": str(files.key),
            # The identity that matters is the role the stack's CA signed, not a host name: every
            # peer is on loopback, and gossip hands out the endpoints each peer listens on.
            "verify_name_on_connect": False}
        entries["access_control"] = access_control(by="certificate")
    elif settings.bus_tls_ca or settings.bus_tls_cert:
        tls = {"root_ca_certificate": str(settings.bus_tls_ca) if settings.bus_tls_ca else None,
               "listen_certificate": str(settings.bus_tls_cert) if settings.bus_tls_cert else None,
               "listen_private_key": str(settings.bus_tls_key) if settings.bus_tls_key else None}
        entries["transport/link/tls"] = {key: value for key, value in tls.items() if value}
    if settings.bus_auth != "off":
        if mode == "router":
            # A router only accepts links (its clients dial it): it checks, it presents nothing,
            # and it knows each client's role, so it enforces what each role may do.
            entries["transport/auth/usrpwd"] = {"dictionary_file": str(dictionary_path(settings))}
            entries["access_control"] = access_control(by="user")
        else:
            # Every session presents its role's credentials and checks its peers' against the
            # same dictionary: a session without them cannot open a transport to any of ours.
            user, password, dictionary = bus_credentials(settings, role)
            entries["transport/auth/usrpwd"] = {"user": user, "password": password, "dictionary_file": str(dictionary)}
    return entries


def nested(entries: dict[str, object]) -> dict[str, object]:
    """``{"a/b": 1}`` -> ``{"a": {"b": 1}}``: a config file's shape."""
    out: dict[str, object] = {}
    for key, value in entries.items():
        *parents, leaf = key.split("/")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return out


def open_session(settings: ServiceSettings, *, listen: bool | None = None, role: str = "tool") -> zenoh.Session:
    """Open a Zenoh session with :func:`zenoh_config`."""
    return zenoh.open(zenoh_config(settings, listen=listen, role=role))
