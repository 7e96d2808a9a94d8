"""``shadowqr serve``: the browser app (see :mod:`shadowqr.web` and docs/web.md)."""
from __future__ import annotations

import argparse
import ipaddress
import os
import sys
import threading
import webbrowser

from ..errors import MissingDependencyError, OptionError

HELP = ("open the browser app: drop a model, pick the spot, see the code under room light and "
        "under the lamp, download the part (needs the web extra)")


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default 127.0.0.1: this computer only)")
    parser.add_argument("--port", type=int, default=8765, help="port (default %(default)s)")
    parser.add_argument("--open", action="store_true", help="open the page in a web browser")
    parser.add_argument("--max-upload-mb", type=float, default=200.0, metavar="MB",
                        help="largest mesh file accepted (default %(default)g MB)")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="jobs run at once (default and at most: the core count, "
                             f"{os.cpu_count() or 1} here)")
    parser.add_argument("--max-faces", type=int, default=2_000_000, metavar="N",
                        help="most triangles a mesh may have (default %(default)d)")
    parser.add_argument("--job-timeout", type=float, default=900.0, metavar="S",
                        help="a job running longer than this is stopped and fails "
                             "(default %(default)g s)")
    parser.add_argument("--max-meshes", type=int, default=64, metavar="N",
                        help="uploads kept at once; the least recently used beyond it is "
                             "dropped (default %(default)d)")
    parser.add_argument("--max-queue", type=int, default=16, metavar="N",
                        help="jobs that may wait for a worker; more are refused with HTTP 429 "
                             "and a Retry-After (default %(default)d)")
    parser.add_argument("--expire-minutes", type=float, default=60.0, metavar="MIN",
                        help="finished jobs and unused uploads are deleted after this long "
                             "(default %(default)g)")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def run(args) -> int:
    try:
        import uvicorn

        from ..web import Settings, create_app
    except ImportError as exc:
        raise MissingDependencyError(f"shadowqr serve needs the web extra ({exc.name} is not "
                                     "installed): pip install 'shadowqr[web]'") from None
    if not 0 < args.port < 65536:
        raise OptionError(f"--port must be 1-65535, got {args.port}")
    if not args.max_upload_mb > 0:
        raise OptionError(f"--max-upload-mb must be positive, got {args.max_upload_mb:g}")
    if args.workers is not None and args.workers < 1:
        raise OptionError(f"--workers must be at least 1, got {args.workers}")
    if args.max_faces < 1:
        raise OptionError(f"--max-faces must be at least 1, got {args.max_faces}")
    if not args.job_timeout > 0:
        raise OptionError(f"--job-timeout must be a positive number of seconds, got "
                          f"{args.job_timeout:g}")
    if args.max_queue < 0:
        raise OptionError(f"--max-queue must be 0 or more, got {args.max_queue}")
    if args.max_meshes < 1:
        raise OptionError(f"--max-meshes must be at least 1, got {args.max_meshes}")
    if not args.expire_minutes > 0:
        raise OptionError(f"--expire-minutes must be positive, got {args.expire_minutes:g}")
    if not is_loopback(args.host):
        print(f"shadowqr: warning: serving on {args.host}: anyone who can reach this computer "
              "can upload meshes and run jobs here (there is no login); use the default "
              "--host 127.0.0.1 to keep it to this computer", file=sys.stderr)
    ttl = 60.0 * args.expire_minutes
    app = create_app(Settings(max_upload_mb=args.max_upload_mb, workers=args.workers,
                              job_ttl_s=ttl, mesh_ttl_s=ttl, max_faces=args.max_faces,
                              job_timeout_s=args.job_timeout, max_queue=args.max_queue,
                              max_meshes=args.max_meshes))
    shown = f"[{args.host}]" if ":" in args.host else args.host
    url = f"http://{'127.0.0.1' if args.host in ('0.0.0.0', '::') else shown}:{args.port}/"
    print(f"shadowqr serve: open {url} (Ctrl+C stops)", file=sys.stderr)
    if args.open:
        threading.Timer(1.0, webbrowser.open, args=(url,)).start()
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning")
    return 0
