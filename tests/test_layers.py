"""The one table of safety layers (dopcbf_gym/layers.py): every list of layers is derived from it (layer_sets.py)."""

from __future__ import annotations

import ast
from pathlib import Path
from typing import get_args

import pytest

import dopcbf_gym
from dopcbf_gym import layer_sets as S
from dopcbf_gym import layers as L

ROOT = Path(dopcbf_gym.__file__).parent


def test_the_layer_type_names_the_table():
    assert get_args(L.Layer) == L.LAYERS == tuple(s.name for s in L.LAYER_SPECS)


def test_the_derived_sets_follow_the_table():
    assert L.PROJECTING_LAYERS == ("dopcbf", "docbf", "cbf", "robust")
    assert S.ESTIMATE_LAYERS == ("dopcbf", "docbf", "none")
    assert S.DISTURBANCE_LAYERS == ("dopcbf", "docbf", "robust")
    assert set(S.PAPER_LAYERS) <= set(L.PROJECTING_LAYERS)


@pytest.mark.parametrize("name", ["FALLBACK_LAYERS", "PAPER_ORDER", "QUADROTOR_ORDER", "BASELINE_FIRST"])
def test_every_ordering_is_the_tables_set_in_its_own_order(name):
    order = getattr(L, name) if hasattr(L, name) else getattr(S, name)
    among = L.LAYERS if "none" in order else L.PROJECTING_LAYERS
    assert sorted(order) == sorted(among) and len(set(order)) == len(order), (name, order)


def test_the_orderings_are_the_published_ones():
    """The order of the generated tables and figures (and of the generated decision loops): unchanged."""
    assert L.FALLBACK_LAYERS == ("robust", "docbf", "dopcbf", "cbf")
    assert S.PAPER_ORDER == ("cbf", "docbf", "dopcbf", "robust")
    assert S.QUADROTOR_ORDER == ("dopcbf", "docbf", "robust", "cbf")
    assert S.BASELINE_FIRST == ("none", "dopcbf", "docbf", "cbf", "robust")


def test_ordered_appends_the_rest_and_rejects_what_is_no_layer():
    assert S.ordered("robust") == ("robust", "dopcbf", "docbf", "cbf")
    with pytest.raises(ValueError, match="distinct layers"):
        S.ordered("none")  # not a projecting layer
    with pytest.raises(ValueError, match="distinct layers"):
        S.ordered("cbf", "cbf")


def test_no_module_writes_the_layer_set_by_hand():
    """A tuple, list or set of three or more layer names outside layers.py is a copy of the table: derive it."""
    names = set(L.LAYERS)
    copies = []
    files = [
        p for p in ROOT.rglob("*.py") if "_generated" not in p.parts and p.name not in ("layers.py", "layer_sets.py")
    ]
    tests = [p for p in Path(__file__).parent.glob("*.py") if p.name != Path(__file__).name]  # this file pins them
    for path in [*files, *tests]:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
                strings = [e.value for e in node.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)]
                if len(strings) >= 3 and set(strings) <= names:
                    copies.append(f"{path.name}:{node.lineno} {strings}")
    assert not copies, "layer sets written by hand (use dopcbf_gym.layers):\n" + "\n".join(copies)
