"""Layering: the library (abstraction, planner, agents, envs, config, errors, metrics) never imports the
app layer (the command-line tools and the training loop); docs/architecture.md, "Layers"."""
import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "daqn"
LIBRARY = ("abstraction", "planner", "agents", "envs", "config", "errors", "metrics", "fast_paths",
           "presets")
APP = ("train", "evaluate", "plot", "head_audit", "planner_report", "run_dir", "logging", "checkpoint")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path):
    """(line, imported dotted name) for every import in ``path``, in functions too; relative imports
    resolved, ``from daqn import x`` read as ``daqn.x``, and ``importlib.import_module("...")`` with
    a literal name counted."""
    name = module_name(path)
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            yield node.lineno, module
            for alias in node.names:
                yield node.lineno, f"{module}.{alias.name}"
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", None))
              in ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)):
            yield node.lineno, node.args[0].value


def library_files():
    for entry in LIBRARY:
        target = PACKAGE / entry
        yield from sorted(target.rglob("*.py")) if target.is_dir() else [target.with_suffix(".py")]
    yield PACKAGE / "__init__.py"  # imported by everything: it must stay below both layers


def test_every_top_level_module_has_a_layer():
    entries = {p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__"}
    entries |= {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    unassigned = sorted(entries - set(LIBRARY) - set(APP))
    assert not unassigned, f"daqn modules in neither layer (add them to LIBRARY or APP here): {unassigned}"


def test_library_never_imports_the_app_layer():
    app = {f"daqn.{name}" for name in APP}
    offences = {}
    for path in library_files():
        assert path.is_file(), f"library module {path} is missing"
        for line, imported in imported_modules(path):
            if any(imported == m or imported.startswith(m + ".") for m in app):
                where = f"{module_name(path)} ({path.relative_to(PACKAGE.parent)}:{line})"
                # ``from daqn.train import x`` yields daqn.train and daqn.train.x: name the shorter
                offences[where] = min(offences.get(where, imported), imported, key=len)
    assert not offences, "the library imports the app layer (move the code up, or the import into the app):\n  " + \
        "\n  ".join(f"{where} imports {imported}" for where, imported in sorted(offences.items()))


def test_the_import_scan_sees_imports_inside_functions_and_relative_ones():
    # guard against a scan that silently finds nothing
    found = {name for path in library_files() for _, name in imported_modules(path)}
    assert "daqn.errors" in found and "daqn.abstraction.transform" in found
    probe = PACKAGE / "agents" / "loss.py"
    assert any(name.startswith("torchrl") for _, name in imported_modules(probe))


@pytest.mark.parametrize("package", ["daqn.abstraction"])
def test_importing_the_abstraction_leaves_envs_and_app_unimported(package):
    code = f"import json, sys, {package}; print(json.dumps(sorted(m for m in sys.modules if m.startswith('daqn'))))"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120,
                          cwd=PACKAGE.parent)
    assert proc.returncode == 0, proc.stderr
    loaded = json.loads(proc.stdout.strip().splitlines()[-1])
    unwanted = [m for m in loaded if m == "daqn.envs" or m.startswith("daqn.envs.")
                or m.split(".")[1:2] and m.split(".")[1] in APP]
    assert not unwanted, f"import {package} also imported {unwanted}"
