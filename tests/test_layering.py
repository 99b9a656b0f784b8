"""Import contracts of the three layers (docs/architecture.md "Layers"):

* ``remesh/`` imports none of torch, fastapi, onnxruntime, ``model_export``, ``service``,
  ``evaluation``;
* ``service/`` never imports torch, ``model_export`` or ``evaluation`` (nor matplotlib: the
  image has the ``serve`` extra only);
* ``evaluation/`` never imports torch or ``model_export``;
* ``batch/`` (the Ray pool, URIs: a bottom layer every other may use) imports none of this
  project's other packages, torch, fastapi or onnxruntime;
* ``onnxsession/`` (the one onnxruntime session factory) imports nothing of this project, and
  ``model_export/`` never imports ``service`` or ``evaluation`` (its parity check opens the
  model through ``onnxsession``, as the service does);
* torch lives in ``model_export/`` only; ``ray`` and ``fsspec`` (the ``ray`` extra) are imported
  lazily, by a ``--ray`` run only.

Checked twice: an AST scan of every import statement in every file (lazy imports inside
functions included), and every module imported in a fresh interpreter whose ``sys.modules``
is then read (what the imports pull in transitively).
"""

from __future__ import annotations

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: package -> top-level modules it must never import
FORBIDDEN = {
    "remesh": {"torch", "fastapi", "starlette", "onnxruntime", "model_export", "service",
               "evaluation", "matplotlib"},
    "service": {"torch", "model_export", "evaluation", "matplotlib"},
    "evaluation": {"torch", "model_export"},
    "batch": {"torch", "fastapi", "starlette", "onnxruntime", "matplotlib", "remesh",
              "model_export", "service", "evaluation"},
    "subdivnet": {"torch"},
    "onnxsession": {"torch", "fastapi", "starlette", "matplotlib", "remesh", "model_export",
                    "service", "evaluation", "batch"},
    "model_export": {"service", "evaluation", "fastapi", "starlette"},
}

#: optional packages no module may pull in at import time
LAZY = {"ray", "fsspec"}


def _imported_roots(path: Path, own: str | None = None) -> set[str]:
    """Top-level names of every ``import`` / ``from ... import`` in a file (relative imports
    resolved to the file's own package, ``own`` or the file's top folder under the root)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    own = own or path.relative_to(ROOT).parts[0]
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            roots.add(own if node.level else (node.module or "").split(".")[0])
    return roots


def _modules(package: str) -> list[str]:
    found = pkgutil.walk_packages([str(ROOT / package)], prefix=f"{package}.")
    return sorted({m.name for m in found} | {package})


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_forbidden_import_statement(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no files in {package}/"
    bad = {str(p.relative_to(ROOT)): sorted(_imported_roots(p) & FORBIDDEN[package])
           for p in files}
    assert {k: v for k, v in bad.items() if v} == {}


def test_the_scan_sees_lazy_and_relative_imports(tmp_path):
    """The scanner itself can fail: a lazy ``import torch`` and ``from ..x`` are found."""
    p = tmp_path / "probe.py"
    p.write_text("def f():\n    import torch.nn\n    from .registry import ModelRegistry\n"
                 "    from model_export.train import train\n")
    assert _imported_roots(p, "service") == {"torch", "service", "model_export"}


def _modules_after(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", f"{code}\nimport sys\nprint(' '.join(sys.modules))"],
        capture_output=True, text=True, check=True, cwd=ROOT,
    )
    return set(out.stdout.split())


@pytest.mark.parametrize("package", ["remesh", "service", "evaluation", "batch"])
def test_importing_every_module_pulls_in_nothing_forbidden(package):
    mods = _modules(package)
    assert len(mods) >= 2
    loaded = _modules_after("\n".join(f"import {m}" for m in mods))
    assert set(mods) <= loaded  # every module really was imported
    assert {m.split(".")[0] for m in loaded} & (FORBIDDEN[package] | LAZY) == set()


def test_cli_parser_is_torch_free():
    mods = _modules_after("from subdivnet.cli import build_parser\nbuild_parser()")
    assert "torch" not in mods and "matplotlib" not in mods


def test_no_service_module_over_300_lines():
    """The serving half stays readable: a file per stage, none over 300 lines."""
    sizes = {str(p.relative_to(ROOT)): len(p.read_text().splitlines())
             for p in (ROOT / "service").rglob("*.py")}
    assert len(sizes) > 10 and {k: n for k, n in sizes.items() if n > 300} == {}


def _module_graph() -> dict[str, set[str]]:
    """Every module of this project -> the project modules it imports (every statement, lazy
    ones included; ``from pkg import name`` resolved to ``pkg.name`` where that is a module)."""
    mods: dict[str, Path] = {}
    for pkg in [*FORBIDDEN, "batch"]:
        for p in (ROOT / pkg).rglob("*.py"):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for m, p in mods.items():
        base = m if p.name == "__init__.py" else m.rpartition(".")[0]
        deps: set[str] = set()
        for node in ast.walk(ast.parse(p.read_text(), filename=str(p))):
            if isinstance(node, ast.Import):
                deps |= {r for a in node.names if (r := resolve(a.name))}
            elif isinstance(node, ast.ImportFrom):
                full = node.module or ""
                if node.level:
                    b = base
                    for _ in range(node.level - 1):
                        b = b.rpartition(".")[0]
                    full = f"{b}.{full}" if full else b
                for a in node.names:
                    sub = f"{full}.{a.name}"
                    if r := (sub if sub in mods else resolve(full)):
                        deps.add(r)
        graph[m] = deps - {m}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_modules_imports_form_a_dag():
    """No import circle anywhere (issue 32: four were left; a circle means two modules that are
    one, or a helper living in the wrong one)."""
    graph = _module_graph()
    assert "batch.executor" in graph and "service.gallery.fill" in graph["service.gallery.commands"]
    assert _cycles(graph) == []
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
