"""The package's layering, read from the diagram of docs/architecture.md (the one map; the doc cannot drift).

Checked: every top-level module and subpackage of ``dopcbf_gym`` is drawn in exactly one layer; every
import goes to its own layer or a lower one (module-level and lazy in-function imports alike, and modules
named by a string: ``importlib.import_module("dopcbf_gym.X")``, a Gymnasium entry point); no two modules or
subpackages import each other in a cycle; every subpackage imports on its own.
"""

from __future__ import annotations

import ast
import importlib
import pkgutil
import re
import shutil
from collections import defaultdict
from pathlib import Path

import pytest

import dopcbf_gym

ROOT = Path(dopcbf_gym.__file__).parent
DOC = ROOT.parent / "docs" / "architecture.md"
DOC_NAME = "docs/architecture.md"
SUBPACKAGES = sorted(m.name for m in pkgutil.iter_modules([str(ROOT)]) if m.ispkg)
#: a module spelled out in the diagram: ``model.py``, ``agents/``, ``__init__.py`` (the package's root)
_MODULE = re.compile(r"(\w+)(?:/|\.py)")
#: a string that names one of the package's modules (``importlib``, entry points): ``dopcbf_gym.envs.x:Cls``
_NAMED = re.compile(r"dopcbf_gym((?:\.\w+)+)(?::[\w.]+)?")
_COUNTS = {"one": 1, "two": 2, "three": 3, "four": 4, "five": 5, "six": 6, "seven": 7, "eight": 8, "nine": 9}

Graph = dict[str, dict[str, list[str]]]


def layer_map(text: str) -> list[tuple[str, list[str]]]:
    """The doc's first code block, top to bottom: ``(layer, [module, ...])``.

    A layer starts with a line whose first column holds its name; its modules (``x.py``, ``x/``) follow on
    that line and on indented continuation lines, then the description; a line ``|`` separates layers.
    """
    block = re.search(r"```\w*\n(.*?)```", text, re.S)
    assert block, f"{DOC_NAME} has no diagram (its first code block)"
    layers: list[tuple[str, list[str]]] = []
    for line in block.group(1).splitlines():
        if not line.strip() or line.strip() == "|":
            continue
        tokens = line.split()
        if not line[0].isspace():
            layers.append((tokens.pop(0), []))
        assert layers, f"{DOC_NAME}: the diagram's first line must start with a layer's name: {line!r}"
        for token in tokens:
            if not (m := _MODULE.fullmatch(token)):
                break  # the description
            layers[-1][1].append(m.group(1))
    return layers


LAYERS = layer_map(DOC.read_text())


def units(root: Path = ROOT) -> list[str]:
    """The package's top-level modules and subpackages, and ``__init__`` (the package's root)."""
    return ["__init__", *sorted(m.name for m in pkgutil.iter_modules([str(root)]))]


def _unit(parts: list[str], known: set[str]) -> str:
    """``[dopcbf_gym, agents, rl]`` -> ``agents``; ``[dopcbf_gym]`` or a name defined in the root -> ``__init__``."""
    return parts[1] if len(parts) > 1 and parts[1] in known else "__init__"


def import_graph(root: Path = ROOT, named: bool = True) -> Graph:
    """unit -> imported unit -> the places (``path:line``).

    Counts every ``from dopcbf_gym.X import`` / ``import dopcbf_gym.X`` (relative ones too), at module level
    or inside functions, and (``named``) every string constant naming a module (``"dopcbf_gym.X[:attr]"``,
    docstrings aside). ``from dopcbf_gym import NAME`` is an import of the root (``__init__``) unless ``NAME``
    is a module; a bare ``import dopcbf_gym`` is no edge (Python runs the root before any of its modules).
    """
    known = set(units(root))
    graph: Graph = defaultdict(lambda: defaultdict(list))
    for path in sorted(root.rglob("*.py")):
        parts = [root.name, *path.relative_to(root).with_suffix("").parts]
        package = parts[:-1]  # the package the file is in (for relative imports)
        src = _unit([p for p in parts if p != "__init__"], known)
        tree = ast.parse(path.read_text())
        docstrings = {
            id(n.body[0].value)
            for n in ast.walk(tree)
            if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
            and n.body
            and isinstance(n.body[0], ast.Expr)
            and isinstance(n.body[0].value, ast.Constant)
        }
        for node in ast.walk(tree):
            targets: list[list[str]] = []
            if isinstance(node, ast.ImportFrom):
                base = package[: len(package) - node.level + 1] if node.level else []
                module = [*base, *(node.module.split(".") if node.module else [])]
                if module == [root.name]:
                    targets = [[root.name, a.name] for a in node.names]
                elif module[:1] == [root.name]:
                    targets = [module]
            elif isinstance(node, ast.Import):
                targets = [a.name.split(".") for a in node.names if a.name.startswith(f"{root.name}.")]
            elif (
                named and isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings
            ):
                m = _NAMED.fullmatch(node.value)
                targets = [[root.name, *m.group(1).split(".")[1:]]] if m else []
            for t in targets:
                if (dst := _unit(t, known)) != src:
                    graph[src][dst].append(f"{path.relative_to(root)}:{node.lineno}")
    return graph


def unmapped(layers: list[tuple[str, list[str]]], root: Path = ROOT) -> list[str]:
    """What the diagram gets wrong about the package's modules: one message per module."""
    drawn = [m for _, mods in layers for m in mods]
    out = [f"{u} has no layer: add it to a layer of the diagram in {DOC_NAME}" for u in units(root) if u not in drawn]
    out += [
        f"{m} is drawn in the diagram of {DOC_NAME} but is no module of the package"
        for m in drawn
        if m not in units(root)
    ]
    out += [f"{m} is drawn in {drawn.count(m)} layers of {DOC_NAME}" for m in sorted(set(drawn)) if drawn.count(m) > 1]
    return out


def upward_imports(graph: Graph, layers: list[tuple[str, list[str]]]) -> list[str]:
    """Every import of a higher layer: ``file:line importer -> imported (layer a -> layer b)``."""
    rank = {m: (len(layers) - i, name) for i, (name, mods) in enumerate(layers) for m in mods}
    out = []
    for src in sorted(graph):
        for dst, places in sorted(graph[src].items()):
            if src in rank and dst in rank and rank[dst][0] > rank[src][0]:
                out += [f"{p} {src} -> {dst} (layer {rank[src][1]} -> layer {rank[dst][1]})" for p in places]
    return out


def _cycle(graph: Graph) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(u: str) -> list[str] | None:
        state[u] = 1
        stack.append(u)
        for v in graph.get(u, {}):
            if state.get(v) == 1:
                return stack[stack.index(v) :] + [v]
            if v not in state and (found := visit(v)):
                return found
        state[u] = 2
        stack.pop()
        return None

    for u in list(graph):
        if u not in state and (found := visit(u)):
            return found
    return None


@pytest.mark.parametrize("name", SUBPACKAGES)
def test_every_subpackage_imports_on_its_own(name):
    importlib.import_module(f"dopcbf_gym.{name}")


def test_no_import_cycle_between_subpackages_and_modules():
    # imports only: a module named by a string is loaded when the string is used (compile.SHIPPED names
    # the systems, whose own imports reach compile again through filter: a lazy loop, never an import-time one)
    graph = import_graph(named=False)
    cycle = _cycle(graph)
    if cycle:
        hops = [f"{a} -> {b} ({graph[a][b][0]})" for a, b in zip(cycle, cycle[1:], strict=False)]
        pytest.fail("import cycle: " + "; ".join(hops))


def test_the_cycle_check_finds_a_cycle():
    assert _cycle({"a": {"b": ["x"]}, "b": {"c": ["y"]}, "c": {"a": ["z"]}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b": ["x"]}, "b": {}}) is None


def test_the_doc_states_as_many_layers_as_it_draws():
    first = DOC.read_text().split("\n\n")[1]  # the paragraph under the title
    stated = re.match(r"(\w+) layers", first)
    assert stated and _COUNTS.get(stated.group(1).lower()) == len(LAYERS), (first[:60], [n for n, _ in LAYERS])
    assert len({n for n, _ in LAYERS}) == len(LAYERS) and all(mods for _, mods in LAYERS), LAYERS


def test_every_module_has_exactly_one_layer():
    problems = unmapped(LAYERS)
    assert not problems, "\n".join(problems)


def test_imports_go_only_down_the_layers():
    """A module imports its own layer (without a cycle, checked above) and the layers below it, never a higher one."""
    bad = upward_imports(import_graph(), LAYERS)
    assert not bad, f"imports of a higher layer ({DOC_NAME}):\n" + "\n".join(bad)


def test_the_layer_check_reports_a_planted_upward_import():
    graph = import_graph()
    before = set(upward_imports(graph, LAYERS))
    graph["model"]["agents"].append("model.py:1")
    assert set(upward_imports(graph, LAYERS)) - before == {"model.py:1 model -> agents (layer bottom -> layer agents)"}


def _copy(tmp_path: Path) -> Path:
    root = tmp_path / "dopcbf_gym"
    shutil.copytree(
        ROOT, root, ignore=lambda d, names: [n for n in names if not (n.endswith(".py") or Path(d, n).is_dir())]
    )
    return root


def test_the_layer_check_reads_lazy_and_named_imports_in_a_copy_of_the_package(tmp_path):
    root = _copy(tmp_path)
    before, missing = set(upward_imports(import_graph(root), LAYERS)), set(unmapped(LAYERS, root))
    model = root / "model.py"
    text = model.read_text()
    n = text.count("\n")
    model.write_text(
        text
        + "\n\ndef _planted():\n    from dopcbf_gym.agents import simple\n\n"
        + '    return simple, importlib.import_module("dopcbf_gym.commands.train")\n'
    )
    (root / "newmodule.py").write_text('"""A module nobody placed."""\n')
    assert set(upward_imports(import_graph(root), LAYERS)) - before == {
        f"model.py:{n + 4} model -> agents (layer bottom -> layer agents)",  # a lazy import
        f"model.py:{n + 6} model -> commands (layer bottom -> layer commands)",  # a module named by a string
    }
    assert set(unmapped(LAYERS, root)) - missing == {
        f"newmodule has no layer: add it to a layer of the diagram in {DOC_NAME}"
    }
