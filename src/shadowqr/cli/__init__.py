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


#: Flags whose values may start with '-' ("--at -1,0,10", "--print-up -Z"), which argparse
#: would otherwise read as an option.
_SIGNED_FLAGS = ("--at", "--print-up")


def _bind_negative_values(argv: list[str]) -> list[str]:
    """``argv`` with each signed flag and a value starting with '-' joined by '='."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] in _SIGNED_FLAGS and i + 1 < len(argv) and argv[i + 1].startswith("-") \
                and not argv[i + 1].startswith("--"):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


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
    args = parser.parse_args(_bind_negative_values(argv))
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
