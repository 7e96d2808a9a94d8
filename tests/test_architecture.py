"""The rooms of the package say who may use them: no module imports another module's
``_private`` name, the faces do not import each other, the phone sits below the simulator and
the verifier, and every module imports on its own (no import loop held together by order)."""
from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "shadowqr"


def _modules() -> list[str]:
    names = []
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(SRC).with_suffix("").parts
        names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def _imports(path: Path):
    """(module imported, names imported) of every import in ``path``, resolved to absolute."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    parts = path.relative_to(SRC).with_suffix("").parts
    package = parts[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                module = ".".join(base + ((node.module,) if node.module else ()))
            else:
                module = node.module or ""
            yield module, [alias.name for alias in node.names]
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, []


def _private_uses(path: Path) -> list[str]:
    """``module._name`` attribute uses of an imported shadowqr module."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            imported |= {a.asname or a.name for a in node.names}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                and node.value.id in imported and node.attr.startswith("_") \
                and not node.attr.startswith("__"):
            found.append(f"{node.value.id}.{node.attr}")
    return found


def test_no_module_imports_another_modules_private_name():
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for module, names in _imports(path):
            if module.startswith("shadowqr"):
                offenders += [f"{path.relative_to(SRC)}: {module}.{n}" for n in names
                              if n.startswith("_") and not n.startswith("__")]
        offenders += [f"{path.relative_to(SRC)}: {use}" for use in _private_uses(path)]
    assert offenders == []


@pytest.mark.parametrize("room, below", [
    ("shadowqr.web", "shadowqr.cli"), ("shadowqr.batch", "shadowqr.cli"),
    ("shadowqr.batch", "shadowqr.web"), ("shadowqr.phone", "shadowqr.verify"),
    ("shadowqr.phone", "shadowqr.simulate"), ("shadowqr.simulate", "shadowqr.verify"),
    ("shadowqr.config", "shadowqr.cli"),
])
def test_a_room_does_not_import_the_one_it_must_not(room, below):
    folder = PACKAGE.joinpath(*room.split(".")[1:])
    paths = sorted(folder.rglob("*.py")) if folder.is_dir() else [folder.with_suffix(".py")]
    wrong = [f"{p.relative_to(SRC)}: {m}" for p in paths for m, _ in _imports(p)
             if m == below or m.startswith(below + ".")]
    assert wrong == []


def test_the_version_is_read_from_its_own_module():
    """``__version__`` from ``_version``, never back through the package's ``__init__``."""
    wrong = [str(p.relative_to(SRC)) for p in sorted(PACKAGE.rglob("*.py"))
             for m, names in _imports(p) if m == "shadowqr" and "__version__" in names]
    assert wrong == []


def test_every_module_imports_alone():
    """Each module in a fresh interpreter, first: an import loop shows as an ImportError."""
    optional = {"shadowqr.web": "fastapi", "shadowqr.web.app": "fastapi",
                "shadowqr.web.jobs": "fastapi", "shadowqr.web.store": "fastapi",
                "shadowqr.cli.serve": "fastapi"}
    names = [n for n in _modules()
             if n not in optional or importlib.util.find_spec(optional[n]) is not None]
    script = ("import importlib, sys\nfailed = []\nfor name in sys.argv[1:]:\n"
              "    for loaded in [m for m in sys.modules if m.startswith('shadowqr')]:\n"
              "        del sys.modules[loaded]\n"
              "    try:\n        importlib.import_module(name)\n"
              "    except Exception as exc:\n        failed.append(f'{name}: {exc!r}')\n"
              "print('\\n'.join(failed))\n")
    run = subprocess.run([sys.executable, "-c", script, *names], capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == ""
