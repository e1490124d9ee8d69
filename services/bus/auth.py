"""Who may join the stack's Zenoh bus: Zenoh's user/password authentication, with a generated secret.

Without it any local process (and, beyond loopback, any host) could open a session on the
stack's port, list the services, command the stage, abort a run. With ``bus_auth =
"usrpwd"`` (the default) every session of the stack presents the user ``piezolab`` and
a password, and every session checks the others against the same dictionary, so a
session without them is refused at the transport's open handshake (before it can declare
or query anything).

The credentials live in ``<data_dir>/bus-secret`` (mode 0600, like the API token), one
line ``piezolab:<password>`` — also the dictionary file Zenoh reads. The first process of
the stack that needs it generates it (linked into place: two starting at once agree on one file);
every service, ``piezolab`` command and test that opens a session with the same settings
reads it. The ``bus_secret`` setting gives the password instead (the same on every host
of a multi-host stack); it is written to that file, since Zenoh reads its dictionary from
a file. A vendor stage presents the same user and password (docs/stage-protocol.md §2).
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

from services.settings import Settings

BUS_USER = "piezolab"
SECRET_FILE = "bus-secret"


def secret_path(settings: Settings) -> Path:
    return Path(settings.data_dir) / SECRET_FILE


def bus_credentials(settings: Settings) -> tuple[str, str, Path]:
    """(user, password, dictionary file) of this stack's bus; generates the secret on first use."""
    path = secret_path(settings)
    path.parent.mkdir(parents=True, exist_ok=True)
    if settings.bus_secret:
        line = f"{BUS_USER}:{settings.bus_secret}\n"
        if not path.exists() or path.read_text() != line:
            temporary = path.with_name(f".{SECRET_FILE}.{os.getpid()}")
            _write_private(temporary, line, exclusive=False)
            temporary.replace(path)
        return BUS_USER, settings.bus_secret, path
    if not path.exists():
        # Written whole under a private name, then linked into place: a process starting at the
        # same moment sees either no file or the complete one, and the first link wins.
        temporary = path.with_name(f".{SECRET_FILE}.{os.getpid()}.{secrets.token_hex(4)}")
        _write_private(temporary, f"{BUS_USER}:{secrets.token_urlsafe(32)}\n", exclusive=True)
        try:
            os.link(temporary, path)
        except FileExistsError:
            pass
        finally:
            temporary.unlink()
    user, password = read_secret(path)
    return user, password, path


def read_secret(path: Path) -> tuple[str, str]:
    """The user and password of a ``user:password`` secret file."""
    text = path.read_text().strip()
    user, colon, password = text.partition(":")
    if not colon or not user or not password or "\n" in text:
        raise ValueError(f"{path}: expected one line user:password (the bus secret)")
    return user, password


def _write_private(path: Path, text: str, *, exclusive: bool) -> None:
    flags = os.O_WRONLY | os.O_CREAT | (os.O_EXCL if exclusive else os.O_TRUNC)
    descriptor = os.open(path, flags, 0o600)
    with os.fdopen(descriptor, "w") as file:
        file.write(text)
