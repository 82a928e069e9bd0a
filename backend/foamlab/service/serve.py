"""``foamlab serve``: start the lab (dashboard + API) with uvicorn."""

from __future__ import annotations

import sys


def register(sub) -> None:
    p = sub.add_parser("serve", help="start the lab: dashboard and HTTP API",
                       description="Start the lab. Settings also come from FOAMLAB_* "
                                   "environment variables (flags win).")
    p.add_argument("--host", help="address to bind (default 127.0.0.1; others need a token)")
    p.add_argument("--port", type=int, help="port (default 8000)")
    p.add_argument("--data", help="data folder (default ./foamlab-data)")
    p.add_argument("--workers", type=int, help="worker processes (default: number of cores)")
    p.add_argument("--token", help="bearer token for state-changing requests "
                                   "(or FOAMLAB_TOKEN)")
    p.add_argument("--log-level", default="info",
                   choices=["critical", "error", "warning", "info", "debug"])
    p.set_defaults(func=cmd_serve)


def cmd_serve(args) -> int:
    import logging

    import uvicorn
    from pydantic import ValidationError

    from .core.config import Settings
    from .core.security import ensure_token
    from .main import create_app

    overrides = {k: v for k, v in {"host": args.host, "port": args.port, "data_dir": args.data,
                                   "workers": args.workers, "token": args.token}.items()
                 if v is not None}
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        for e in exc.errors():
            print(f"foamlab: error: {'.'.join(map(str, e['loc']))}: {e['msg']}", file=sys.stderr)
        return 2
    settings, note = ensure_token(settings)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s: %(message)s")
    if note:
        print(f"foamlab: {note}", file=sys.stderr)
    shown = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
    print(f"foamlab: the lab is at http://{shown}:{settings.port}/ (API docs at /docs); "
          f"data in {settings.data_dir.resolve()}", file=sys.stderr, flush=True)
    app = create_app(settings)
    try:
        uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level,
                    timeout_graceful_shutdown=5)
    except RuntimeError as exc:
        print(f"foamlab: error: {exc}", file=sys.stderr)
        return 1
    return 0
