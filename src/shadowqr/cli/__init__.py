"""Command-line interface: a thin shell over the library, one module per subcommand.

Each subcommand module has ``add_args(parser)`` and ``run(args) -> int``. User errors
(``shadowqr.errors.UserError``) become one line on stderr and exit code 2, never a traceback.
"""
from __future__ import annotations

import argparse
import sys

from .._version import __version__
from ..errors import ShadowQRError, UserError
from . import batch, demo, embed, guide, place, serve, sweep, verify

COMMANDS = {"embed": embed, "demo": demo, "verify": verify, "sweep": sweep, "place": place,
            "serve": serve, "guide": guide, "batch": batch}


class _Parser(argparse.ArgumentParser):
    """argparse with the project's error format: one line naming the problem and the fix."""

    def error(self, message: str):
        print(f"shadowqr: error: {message}; see '{self.prog} --help'", file=sys.stderr)
        raise SystemExit(2)


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(
        prog="shadowqr",
        description="Embed a QR code into a 3D-printable mesh that reads under a directional "
                    "light and hides under room light.")
    parser.add_argument("--version", action="version", version=f"shadowqr {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module in COMMANDS.items():
        module.add_args(sub.add_parser(name, help=module.HELP, description=module.HELP))
    argv = list(sys.argv[1:] if argv is None else argv)
    # "--at -1,0,10": a negative first coordinate would read as an option; bind it explicitly.
    for i in range(len(argv) - 1):
        if argv[i] == "--at" and argv[i + 1].startswith("-"):
            argv[i:i + 2] = [f"--at={argv[i + 1]}"]
            break
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return COMMANDS[args.command].run(args)
    except UserError as exc:
        print(f"shadowqr: error: {exc}", file=sys.stderr)
        return 2
    except ShadowQRError as exc:
        # A refusal shadowqr did not expect (an internal limit, not a user error): still one
        # line and nothing written, but a distinct exit code so it can be reported.
        message = str(exc)
        prefix = "" if message.startswith("internal error") else "internal error: "
        print(f"shadowqr: {prefix}{message}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("shadowqr: interrupted; nothing was written", file=sys.stderr)
        return 130
