"""``foamlab serve``: start the lab (dashboard + API) with uvicorn."""

from __future__ import annotations

import shutil
import sys

# the serve flag of each setting (the others are named by their FOAMLAB_* variable)
_FLAGS = {"host": "--host", "port": "--port", "data_dir": "--data", "workers": "--workers",
          "token": "--token", "token_file": "--token-file", "executor": "--executor",
          "scheduler": "--scheduler"}


def register(sub) -> None:
    p = sub.add_parser("serve", help="start the lab: dashboard and HTTP API",
                       description="Start the lab. Settings also come from FOAMLAB_* "
                                   "environment variables (flags win).")
    p.add_argument("--host", help="address to bind (default 127.0.0.1; others need a token)")
    p.add_argument("--port", type=int, help="port (default 8000)")
    p.add_argument("--data", help="data folder (default ./foamlab-data)")
    p.add_argument("--workers", type=int, help="worker processes (default: number of cores)")
    p.add_argument("--token", help="bearer token for state-changing requests "
                                   "(or FOAMLAB_TOKEN); note that ps shows it to every "
                                   "user of the machine: prefer --token-file")
    p.add_argument("--token-file", help="file whose first line is the bearer token "
                                        "(or FOAMLAB_TOKEN_FILE)")
    p.add_argument("--executor", choices=["local", "dask"],
                   help="where jobs run: 'local' worker processes (default) or 'dask' "
                        "(or FOAMLAB_EXECUTOR)")
    p.add_argument("--scheduler", help="Dask scheduler address tcp://HOST:PORT for "
                                       "--executor dask (or FOAMLAB_SCHEDULER)")
    p.add_argument("--log-level", default="info",
                   choices=["critical", "error", "warning", "info", "debug"])
    p.set_defaults(func=cmd_serve)


def port_in_use(host: str, port: int) -> str | None:
    """Why the lab could not listen on ``host:port`` (in use, or not allowed), or None. A
    socket is bound and closed again, with the option uvicorn sets (SO_REUSEADDR), so that a
    port only in TIME_WAIT still counts as free."""
    import errno
    import socket

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                return (f"{host}:{port} is in use by another program (another lab?); "
                        "choose another port")
            if exc.errno == errno.EACCES:
                return f"not allowed to listen on {host}:{port} (ports below 1024 need root)"
            return f"cannot listen on {host}:{port}: {exc.strerror}"
    return None


def cmd_serve(args) -> int:
    import logging

    import uvicorn
    from pydantic import ValidationError

    from .core.config import Settings
    from .core.security import ensure_token
    from .main import create_app
    from .store import DataDirLock, StoreDamaged, check_database

    overrides = {k: v for k, v in {"host": args.host, "port": args.port, "data_dir": args.data,
                                   "workers": args.workers, "token": args.token,
                                   "token_file": args.token_file,
                                   "executor": args.executor,
                                   "scheduler": args.scheduler}.items()
                 if v is not None}
    flags = set(overrides)  # the settings given as flags (the rest come from FOAMLAB_*)
    if args.token is not None or args.token_file is not None:
        # a flag wins over the environment, whichever of the two it is
        overrides.setdefault("token", None)
        overrides.setdefault("token_file", None)
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        for e in exc.errors():
            loc = ".".join(map(str, e["loc"]))
            # named as the user gave it: the flag, or the environment variable
            name = (_FLAGS.get(loc, loc) if loc in flags else f"FOAMLAB_{loc.upper()}") \
                if loc else ""
            msg = e["msg"].removeprefix("Value error, ")
            print(f"foamlab: error: {name + ': ' if name else ''}{msg}", file=sys.stderr)
        return 2
    fresh = not settings.data_dir.exists()
    lock = DataDirLock(settings.data_dir)
    try:
        lock.acquire()  # before anything is printed: a second lab on the folder says only this
    except (RuntimeError, OSError) as exc:
        print(f"foamlab: error: {exc}", file=sys.stderr)
        return 1
    try:
        check_database(settings.data_dir / "foamlab.sqlite3")
    except StoreDamaged as exc:
        lock.release()
        print(f"foamlab: error: {exc}", file=sys.stderr)
        return 1
    busy = port_in_use(settings.host, settings.port)
    if busy:
        lock.release()
        if fresh:  # made for this lab, which does not start: leave no folder behind
            shutil.rmtree(settings.data_dir, ignore_errors=True)
        print(f"foamlab: error: --port {settings.port}: {busy}", file=sys.stderr)
        return 1
    from .jobs.executor import make_executor

    executor = make_executor(settings)
    connect = getattr(executor, "connect", None)
    if connect is not None:  # a remote executor: fail now, clearly, not in the server
        try:
            connect()
        except ConnectionError as exc:
            lock.release()
            print(f"foamlab: error: {exc}", file=sys.stderr)
            return 1
    settings, note = ensure_token(settings)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s: %(message)s")
    if note:
        print(f"foamlab: {note}", file=sys.stderr)
    shown = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
    print(f"foamlab: the lab is at http://{shown}:{settings.port}/ (API docs at /docs); "
          f"data in {settings.data_dir.resolve()}", file=sys.stderr, flush=True)
    app = create_app(settings, executor=executor, data_lock=lock)
    try:
        uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level,
                    timeout_graceful_shutdown=5)
    except RuntimeError as exc:
        print(f"foamlab: error: {exc}", file=sys.stderr)
        return 1
    finally:
        lock.release()
    return 0
