"""Who may join the stack's Zenoh bus, and as which role: Zenoh's user/password authentication.

Without it any local process (and, beyond loopback, any host) could open a session on the
stack's port, list the services, command the stage, abort a run. With ``bus_auth`` on
(``"auto"``, the default, or ``"usrpwd"``) every session presents the user of its role — ``piezolab-stage``,
``piezolab-control``, ``piezolab-ident``, ``piezolab-backend`` or ``piezolab-tool`` (the
``piezolab`` commands, the conformance suite, benchmarks) — and that role's password, and
a session that accepts a link checks it against the dictionary of every role, so a session
without credentials is refused at the transport's open handshake (before it can declare or
query anything). A router also knows *which* role each client is, and its access-control
rules (services/bus/access.py) let each role do only its own part; in peer mode the role
certificates (services/bus/certs.py) tell every peer the same.

The credentials live in ``<data_dir>/bus-secret`` (mode 0600, like the API token), one line
``piezolab-<role>:<password>`` per role — also the dictionary file Zenoh reads. The first
process of the stack that needs it generates it (linked into place: two starting at once
agree on one file); every service, ``piezolab`` command and test that opens a session with
the same settings reads it. A host that runs only some roles (a stage host of a multi-host
stack) needs only their lines: copy those lines, not the file, and that host cannot pose as
the backend. The ``bus_secret`` setting instead gives one password for every role (the same
on every host; simpler, but then any holder can present any role); it is written to the file,
since Zenoh reads its dictionary from a file. A vendor stage presents ``piezolab-stage``
(docs/stage-protocol.md §1).
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

from services.config import ServiceSettings

ROLES = ("stage", "control", "ident", "backend", "tool")
SECRET_FILE = "bus-secret"
LEGACY_USER = "piezolab"  # the one user of files written before roles had their own (rewritten on first use)


def user_of(role: str) -> str:
    """The bus user name of a role."""
    if role not in ROLES:
        raise ValueError(f"role {role!r} is not one of {', '.join(ROLES)}")
    return f"piezolab-{role}"


def secret_path(settings: ServiceSettings) -> Path:
    return Path(settings.data_dir) / SECRET_FILE


def bus_credentials(settings: ServiceSettings, role: str = "tool") -> tuple[str, str, Path]:
    """(user, password, dictionary file) of ``role`` on this stack's bus; generates the secret on first use."""
    user = user_of(role)
    path = secret_path(settings)
    path.parent.mkdir(parents=True, exist_ok=True)
    if settings.bus_secret:
        text = "".join(f"{user_of(each)}:{settings.bus_secret}\n" for each in ROLES)
        if not path.exists() or path.read_text() != text:
            temporary = path.with_name(f".{SECRET_FILE}.{os.getpid()}")
            _write_private(temporary, text, exclusive=False)
            temporary.replace(path)
        return user, settings.bus_secret, path
    if not path.exists():
        _create(path)
    passwords = read_secret(path)
    if set(passwords) == {LEGACY_USER}:
        # One shared password from before roles: every role gets its own now (the stack's
        # processes all read this file, so they move together at their next start).
        temporary = path.with_name(f".{SECRET_FILE}.{os.getpid()}.{secrets.token_hex(4)}")
        _write_private(temporary, _generated(), exclusive=True)
        temporary.replace(path)
        passwords = read_secret(path)
    if user not in passwords:
        raise ValueError(f"{path} has no credentials for the {role} role (user {user}); copy its line "
                         f"'{user}:…' from the bus-secret of the stack's data directory")
    return user, passwords[user], path


def dictionary_path(settings: ServiceSettings) -> Path:
    """The dictionary file a session that accepts links checks its peers against (created if missing)."""
    path = secret_path(settings)
    if not path.exists():
        bus_credentials(settings, "tool")
    return path


def read_secret(path: Path) -> dict[str, str]:
    """The passwords of a ``user:password``-per-line secret file, by user."""
    passwords: dict[str, str] = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        user, colon, password = line.strip().partition(":")
        if not colon or not user or not password:
            raise ValueError(f"{path}, line {number}: expected user:password (the bus secret)")
        passwords[user] = password
    if not passwords:
        raise ValueError(f"{path}: empty (expected one user:password line per role)")
    return passwords


def _generated() -> str:
    return "".join(f"{user_of(role)}:{secrets.token_urlsafe(32)}\n" for role in ROLES)


def _create(path: Path) -> None:
    # Written whole under a private name, then linked into place: a process starting at the
    # same moment sees either no file or the complete one, and the first link wins.
    temporary = path.with_name(f".{SECRET_FILE}.{os.getpid()}.{secrets.token_hex(4)}")
    _write_private(temporary, _generated(), exclusive=True)
    try:
        os.link(temporary, path)
    except FileExistsError:
        pass
    finally:
        temporary.unlink()


def _write_private(path: Path, text: str, *, exclusive: bool) -> None:
    flags = os.O_WRONLY | os.O_CREAT | (os.O_EXCL if exclusive else os.O_TRUNC)
    descriptor = os.open(path, flags, 0o600)
    with os.fdopen(descriptor, "w") as file:
        file.write(text)
