"""Style and structure: flake8, pep257 docstrings, mypy, function length and complexity, no import cycles."""

import ast
import os
import pathlib
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TREES = ["bayes_cad_ros", "test", "tools", "setup.py"]
PACKAGE = pathlib.Path(ROOT) / "bayes_cad_ros"
SOURCES = sorted(PACKAGE.rglob("*.py"))
MAX_LINES = 60


def _run(*args, trees=TREES):
    return subprocess.run([sys.executable, "-m", *args, *trees], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_flake8():
    out = _run("flake8")
    assert out.returncode == 0, out.stdout + out.stderr


def test_pep257_docstrings():
    out = _run("pydocstyle")
    assert out.returncode == 0, out.stdout + out.stderr


def test_mypy_on_the_typed_packages():
    out = _run("mypy", trees=[])               # files and options: setup.cfg [mypy]
    assert out.returncode == 0, out.stdout + out.stderr


def test_functions_are_short_and_not_too_complex():
    long = []
    for path in SOURCES:
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            n = node.end_lineno - node.lineno + 1
            if n > MAX_LINES:
                long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, long
    # radon grades D and worse (cyclomatic complexity > 20)
    out = _run("radon", "cc", "-n", "D", "-s", trees=[str(p.relative_to(ROOT)) for p in SOURCES])
    assert out.returncode == 0 and not out.stdout.strip(), out.stdout + out.stderr


def _module(path):
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def import_graph():
    """Return {module: set of package modules it imports} (module- and function-level imports)."""
    files = {_module(p): p for p in PACKAGE.rglob("*.py")}
    graph = {m: set() for m in files}
    for mod, path in files.items():
        here = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = here[:len(here) - node.level + 1] if node.level else []
                target = ".".join(base + ([node.module] if node.module else []))
                names = [target] + [f"{target}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                while name and name not in files:
                    name = name.rpartition(".")[0]
                if name and name != mod:
                    graph[mod].add(name)
    return graph


def cycles(graph):
    """Return the strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while not comp or comp[-1] != v:
                comp.append(stack.pop())
                on.discard(comp[-1])
            if len(comp) > 1:
                out.append(sorted(comp))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles_and_each_module_imports_alone():
    graph = import_graph()
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]     # the check can fail
    assert graph["bayes_cad_ros.cli"] and "bayes_cad_ros.api" in graph["bayes_cad_ros.session.worker"]
    assert cycles(graph) == []
    # the engine imports nothing of the shell; problems/ nothing of the scene loader
    for mod, deps in graph.items():
        if mod.startswith("bayes_cad_ros.core"):
            assert all(d.startswith("bayes_cad_ros.core") for d in deps), (mod, deps)
        if mod.startswith("bayes_cad_ros.problems"):
            assert not any(d.startswith(("bayes_cad_ros.scene", "bayes_cad_ros.api")) for d in deps), (mod, deps)
    # every module (but the ROS shell, which needs the ROS libraries at import) imports first in a fresh interpreter
    mods = sorted(m for m in graph if not m.startswith("bayes_cad_ros.ros") and m != "bayes_cad_ros.__main__")
    with ThreadPoolExecutor(max_workers=2) as pool:
        runs = list(pool.map(lambda m: subprocess.run([sys.executable, "-c", f"import {m}"], cwd=ROOT,
                                                      capture_output=True, text=True, timeout=300), mods))
    bad = {m: r.stderr.strip().splitlines()[-1:] for m, r in zip(mods, runs) if r.returncode}
    assert not bad, bad
