"""``adagrid serve``: the HTTP rendering service under uvicorn."""

from __future__ import annotations

import argparse

#: Seconds ``adagrid serve`` lets requests in flight finish after SIGTERM or
#: SIGINT (uvicorn's ``timeout_graceful_shutdown``) before it cancels them.
#: Without a bound uvicorn waits for every open request, and an upload whose
#: polygon triangulates for minutes held a SIGTERMed server that long.
SHUTDOWN_GRACE_S = 3.0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "serve",
        help="run the HTTP rendering service",
        description="Run the rendering service.  Without --redis (or ADAGRID_REDIS_URL) it renders in this "
        "process on all cores; with it, tiles go to `adagrid worker` processes.  Other settings come from "
        "ADAGRID_* environment variables (see service/settings.py).  SIGTERM or Ctrl-C stops it within "
        "--shutdown-grace seconds, exit code 0.",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    p.add_argument("--redis", metavar="URL", default=None, help="Redis URL, e.g. redis://localhost:6379/0")
    p.add_argument("--shutdown-grace", metavar="SECONDS", type=float, default=SHUTDOWN_GRACE_S,
                   help=f"on SIGTERM, how long requests in flight may finish before they are cancelled "
                        f"(default {SHUTDOWN_GRACE_S:g})")
    p.set_defaults(func=_serve)


def _serve(args: argparse.Namespace) -> int:
    import signal

    import uvicorn

    from core import AdagridError
    from service.main import create_app
    from service.settings import Settings

    if not args.shutdown_grace >= 0:
        raise AdagridError(f"--shutdown-grace {args.shutdown_grace:g}: give a number of seconds >= 0")
    overrides = {"redis_url": args.redis} if args.redis else {}
    app = create_app(Settings(**overrides))
    server = uvicorn.Server(uvicorn.Config(app, host=args.host, port=args.port,
                                           timeout_graceful_shutdown=args.shutdown_grace))

    # uvicorn takes SIGTERM and SIGINT over while it serves, then gives them
    # back to the handlers it found and raises the one it stopped on again:
    # under the default handlers that kills the process (-15) or raises
    # KeyboardInterrupt.  This handler only asks the server to stop, so a
    # signal before uvicorn takes over is not lost either.
    def stop(signum, frame):
        server.should_exit = True

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, stop)
    server.run()
    if not server.started:  # uvicorn has logged why (the port is taken, ...)
        return 3
    _exit_now(0)


def _exit_now(code: int) -> None:
    """Leave without joining this process's pool threads.  uvicorn has shut
    down and the app's lifespan has closed its executor and upload pool, but a
    parse thread may still triangulate a polygon, or a render thread build or
    trace, for minutes; interpreter exit would join them (concurrent.futures
    joins its workers at exit).  Their work is lost either way (in memory), or
    recovered by the workers' leases (Redis)."""
    import logging
    import os
    import sys

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)
