"""The packages' import graph, read from every module's import statements (``ast``, so
lazy imports inside functions count too): the layers stack as mjxrobust < envs < lab <
{train, eval}, no arrow points up, train and eval never import each other, and no
module imports itself back through others."""

from __future__ import annotations

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
LAYER = {"mjxrobust": 0, "envs": 1, "lab": 2, "train": 3, "eval": 3}


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, pathlib.Path]:
    return {
        _module_name(p): p
        for package in LAYER
        for p in sorted((ROOT / package).rglob("*.py"))
        if "__pycache__" not in p.parts
    }


def _imported(name: str, path: pathlib.Path, modules: dict[str, pathlib.Path]) -> set[str]:
    """The project modules that ``name`` imports: ``from a import b`` names the module
    ``a.b`` when there is one, else ``a``; relative imports are resolved."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                       for a in node.names]  # fmt: skip
        else:
            continue
        for t in targets:
            while t and t not in modules:  # ``import a.b.c`` of a module ``a.b``
                t = t.rpartition(".")[0]
            if t and t.split(".")[0] in LAYER and t != name:
                out.add(t)
    return out


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imported(name, path, modules) for name, path in modules.items()}


def test_the_layers_import_only_downwards_and_train_and_eval_not_each_other(graph):
    assert {"lab.rundir", "lab.policy", "lab.loop", "train.imitation", "eval.robustness"} <= set(
        graph
    )
    bad = []
    for a, targets in graph.items():
        for b in targets:
            pa, pb = a.split(".")[0], b.split(".")[0]
            if LAYER[pb] > LAYER[pa] or {pa, pb} == {"train", "eval"}:
                bad.append(f"{a} -> {b}")
    assert not bad, "imports against the layer order:\n" + "\n".join(sorted(bad))


def test_no_module_imports_itself_back(graph):
    """No cycle (Tarjan's strongly connected components of more than one module)."""
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_the_graph_reader_sees_lazy_and_relative_imports(tmp_path):
    """The reader itself, on a hand-made package: a lazy import in a function, a relative
    one, and ``from package import module`` all count."""
    (tmp_path / "p").mkdir()
    (tmp_path / "p" / "__init__.py").write_text("")
    (tmp_path / "p" / "a.py").write_text("def f():\n    from p import b\n")
    (tmp_path / "p" / "b.py").write_text("from . import c\nimport os\n")
    (tmp_path / "p" / "c.py").write_text("from .a import f\n")
    global ROOT, LAYER
    saved = ROOT, LAYER
    ROOT, LAYER = tmp_path, {"p": 0}
    try:
        modules = _modules()
        found = {n: _imported(n, p, modules) for n, p in modules.items()}
    finally:
        ROOT, LAYER = saved
    assert found == {"p": set(), "p.a": {"p.b"}, "p.b": {"p.c"}, "p.c": {"p.a"}}
