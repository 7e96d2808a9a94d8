"""Compare the packages installed in this interpreter with a lock file's pins.

    python requirements/compare.py requirements/all.lock           # print what differs
    python requirements/compare.py --check requirements/all.lock   # ... and exit 1 if anything does

Only the lock lines whose environment marker holds here count (the lock is universal: it pins
other versions for other Pythons). The project itself is not compared.
"""
from __future__ import annotations

import argparse
import re
import sys
from importlib import metadata

from packaging.markers import Marker
from packaging.utils import canonicalize_name

PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)\s*(?:;\s*([^\\]+?))?\s*\\?\s*$")
PROJECT = "shadowqr"


def locked(path: str) -> dict[str, str]:
    """name -> version for the pins of ``path`` that apply to this interpreter."""
    pins = {}
    with open(path, encoding="utf-8") as handle:
        for line in handle:
            match = PIN.match(line.strip())
            if match is None:
                continue
            name, version, marker = match.groups()
            if marker is None or Marker(marker).evaluate():
                pins[canonicalize_name(name)] = version
    return pins


def installed() -> dict[str, str]:
    """name -> version of every distribution importable here, the project left out."""
    found = {canonicalize_name(d.metadata["Name"]): d.version for d in metadata.distributions()}
    found.pop(PROJECT, None)
    return found


def differences(pins: dict[str, str], have: dict[str, str]) -> list[str]:
    lines = []
    for name in sorted(set(pins) | set(have)):
        want, got = pins.get(name), have.get(name)
        if want == got:
            continue
        if got is None:
            lines.append(f"{name}: locked {want}, not installed")
        elif want is None:
            lines.append(f"{name}: {got} installed, not in the lock")
        else:
            lines.append(f"{name}: locked {want}, installed {got}")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("lock", help="a lock file written by `make lock`")
    parser.add_argument("--check", action="store_true",
                        help="exit 1 when the installed set differs from the lock")
    args = parser.parse_args(argv)
    pins = locked(args.lock)
    diff = differences(pins, installed())
    if not diff:
        print(f"installed packages equal the {len(pins)} pins of {args.lock}")
        return 0
    print(f"{len(diff)} package(s) differ from {args.lock}:")
    for line in diff:
        print(f"  {line}")
    if args.check:
        print("rebuild the environment from the lock: make clean, then make test", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
