"""Bearer-token check for state-changing endpoints, and the token a non-loopback lab needs."""

from __future__ import annotations

import hmac
import os
import secrets
from pathlib import Path

from .config import Settings, is_loopback


def _usable(token: str | None) -> str | None:
    """The token, or None when it is missing, empty or only blanks."""
    if token is None:
        return None
    return token.strip() or None


def token_ok(settings: Settings, authorization: str | None) -> bool:
    """True when the request may change state: the lab has no token, or ``authorization``
    is ``Bearer <the token>``. An empty bearer never matches (not even an empty token)."""
    expected = _usable(settings.token)
    if expected is None:
        return settings.token is None
    if not authorization:
        return False
    scheme, _, value = authorization.partition(" ")
    value = value.strip()
    if scheme.lower() != "bearer" or not value:
        return False
    return hmac.compare_digest(value.encode(), expected.encode())


def ensure_token(settings: Settings) -> tuple[Settings, str | None]:
    """A lab bound to a non-loopback address must have a token: the one given, or one made
    and kept in ``DATA/token`` (mode 0600). An empty or blank token (``FOAMLAB_TOKEN=``, an
    empty token file) counts as none. Returns the settings and a message to print."""
    given = _usable(settings.token)
    if given != settings.token:
        settings = settings.model_copy(update={"token": given})
    if given is not None or is_loopback(settings.host):
        return settings, None
    path = Path(settings.data_dir) / "token"
    token = path.read_text().strip() if path.is_file() else ""
    if not token:
        path.parent.mkdir(parents=True, exist_ok=True)
        token = secrets.token_urlsafe(24)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(token + "\n")
    msg = (f"bound to {settings.host}: state-changing requests need "
           f"'Authorization: Bearer <token>'; the token is in {path}")
    return settings.model_copy(update={"token": token}), msg
