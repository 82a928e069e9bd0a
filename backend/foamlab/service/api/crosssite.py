"""Cross-site request refusal (an ASGI middleware). A lab on 127.0.0.1 without a token is open
to every program on the machine, and a web page in the user's browser could otherwise reach it
with a ``no-cors`` fetch or a form. State changes (POST, PUT, PATCH, DELETE) are refused with
403 when the browser says they come from another site (``Sec-Fetch-Site: cross-site`` or
``same-site``; an ``Origin`` that is not this lab's own, or ``null``), and with 415 when their
body has one of the three content types a page may send without asking first (``text/plain``,
``multipart/form-data``, ``application/x-www-form-urlencoded``). The routes then demand their
exact type (``application/json``; ``application/zip`` for an import), which a cross-site page
cannot set without a CORS preflight, and the lab answers no preflight. Programs (curl, the
Python client) send neither header and are not affected."""

from __future__ import annotations

from urllib.parse import urlsplit

from fastapi.responses import JSONResponse

UNSAFE = frozenset({"POST", "PUT", "PATCH", "DELETE"})
SIMPLE_TYPES = frozenset({"text/plain", "multipart/form-data",
                          "application/x-www-form-urlencoded"})
DEFAULT_PORT = {"http": 80, "https": 443}


def _host_port(netloc: str, default: int | None) -> tuple[str, int | None]:
    """``("host", port)`` of a Host header or URL netloc (IPv6 in brackets)."""
    netloc = netloc.strip().lower()
    if netloc.startswith("["):
        host, _, rest = netloc[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else ""
    else:
        host, _, port = netloc.rpartition(":") if ":" in netloc else (netloc, "", "")
    try:
        return host, int(port) if port else default
    except ValueError:
        return host, -1


def same_origin(origin: str, host_header: str) -> bool:
    """True when ``origin`` (``scheme://host[:port]``) names the lab that ``Host`` names."""
    if not origin or origin == "null" or not host_header:
        return False
    parts = urlsplit(origin)
    if parts.scheme not in DEFAULT_PORT or not parts.netloc:
        return False
    default = DEFAULT_PORT[parts.scheme]
    return _host_port(parts.netloc, default) == _host_port(host_header, default)


def refusal(method: str, headers: dict[bytes, bytes]) -> tuple[int, str] | None:
    """``(status, reason)`` when a request must be refused as cross-site, else None."""
    if method not in UNSAFE:
        return None
    site = headers.get(b"sec-fetch-site", b"").decode("latin-1").strip().lower()
    if site in ("cross-site", "same-site"):
        return 403, (f"cross-site request refused (Sec-Fetch-Site: {site}): the lab accepts "
                     "changes only from its own pages and from programs")
    origin = headers.get(b"origin")
    if origin is not None:
        text = origin.decode("latin-1").strip()
        host = headers.get(b"host", b"").decode("latin-1")
        if not same_origin(text, host):
            return 403, (f"cross-origin request refused: Origin {text[:100]!r} is not this "
                         f"lab ({host[:100]!r})")
    ctype = headers.get(b"content-type", b"").decode("latin-1").split(";")[0].strip().lower()
    if ctype in SIMPLE_TYPES:
        return 415, (f"Content-Type {ctype} is not accepted for changes: send "
                     "application/json (an archive import: application/zip)")
    return None


class CrossSiteGuard:
    """Pure ASGI middleware applying :func:`refusal` before any route runs."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http":
            why = refusal(scope["method"], dict(scope["headers"]))
            if why is not None:
                resp = JSONResponse({"detail": why[1]}, status_code=why[0])
                return await resp(scope, receive, send)
        return await self.app(scope, receive, send)
