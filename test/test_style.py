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


# Modules whose public functions may still lack annotations: exactly those setup.cfg exempts from mypy's
# disallow_untyped_defs (the test below checks that the two lists agree, so an entry leaves both at once).
UNANNOTATED_ALLOWED: set = set()


def _public_defs(tree):
    """Yield (name, node) of the module's public functions and of the public methods of its public classes.

    Dunder methods (``__init__``, ``__call__``, ...) count as public; nested functions do not.
    """
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node.name, node
        elif isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
            for item in node.body:
                if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    yield f"{node.name}.{item.name}", item


def _missing_annotations(fn):
    """Parameters (but a method's ``self``/``cls``) without an annotation, and "return" when it has none."""
    a = fn.args
    params = a.posonlyargs + a.args + a.kwonlyargs + [p for p in (a.vararg, a.kwarg) if p is not None]
    missing = [p.arg for i, p in enumerate(params) if p.annotation is None and not (i == 0 and p.arg in ("self", "cls"))]
    return missing + (["return"] if fn.returns is None else [])


def _mypy_exempt_modules():
    """Modules of setup.cfg's [mypy-...] sections that turn disallow_untyped_defs off."""
    import configparser
    cfg = configparser.ConfigParser()
    cfg.read(os.path.join(ROOT, "setup.cfg"))
    out = set()
    for section in cfg.sections():
        if section.startswith("mypy-") and cfg[section].get("disallow_untyped_defs", "").strip() == "False":
            out |= {m.strip() for m in section[len("mypy-"):].split(",")}
    return out


def test_public_core_and_problems_api_is_annotated():
    exempt = {m for m in _mypy_exempt_modules() if m.startswith(("bayes_cad_ros.core.", "bayes_cad_ros.problems."))}
    assert exempt == UNANNOTATED_ALLOWED, (sorted(exempt ^ UNANNOTATED_ALLOWED), "keep setup.cfg and the list in step")
    bad = []
    for sub in ("core", "problems"):
        for path in sorted((PACKAGE / sub).rglob("*.py")):
            if _module(path) in UNANNOTATED_ALLOWED:
                continue
            for name, fn in _public_defs(ast.parse(path.read_text())):
                last = name.rsplit(".", 1)[-1]
                if last.startswith("_") and not (last.startswith("__") and last.endswith("__")):
                    continue
                missing = _missing_annotations(fn)
                if missing:
                    bad.append(f"{path.relative_to(ROOT)}:{fn.lineno} {name} ({', '.join(missing)})")
    assert not bad, bad
    # the check can fail: a plain function and an annotated one
    fns = ast.parse("def f(x, *a, k=1): pass\ndef g(x: int) -> int: return x\n").body
    assert _missing_annotations(fns[0]) == ["x", "k", "a", "return"] and _missing_annotations(fns[1]) == []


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
