"""Bearer-token check for state-changing endpoints, and the token a non-loopback lab needs."""

from __future__ import annotations

import hmac
import os
import secrets
from pathlib import Path

from .config import Settings, is_loopback


def token_ok(settings: Settings, authorization: str | None) -> bool:
    if settings.token is None:
        return True
    if not authorization:
        return False
    scheme, _, value = authorization.partition(" ")
    return scheme.lower() == "bearer" and hmac.compare_digest(value.strip().encode(),
                                                             settings.token.encode())


def ensure_token(settings: Settings) -> tuple[Settings, str | None]:
    """A lab bound to a non-loopback address must have a token: the one given, or one made
    and kept in ``DATA/token`` (mode 0600). Returns the settings and a message to print."""
    if settings.token is not None or is_loopback(settings.host):
        return settings, None
    path = Path(settings.data_dir) / "token"
    if path.is_file():
        token = path.read_text().strip()
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        token = secrets.token_urlsafe(24)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(token + "\n")
    msg = (f"bound to {settings.host}: state-changing requests need "
           f"'Authorization: Bearer <token>'; the token is in {path}")
    return settings.model_copy(update={"token": token}), msg
