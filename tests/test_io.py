"""The one I/O layer (dopcbf_gym.io) and the one home of the simple agents (dopcbf_gym.agents.simple)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from dopcbf_gym import io


def test_atomic_writers_leave_no_temporary_file_and_keep_the_old_file_on_failure(tmp_path):
    p = tmp_path / "sub" / "a.json"
    io.atomic_write_json(p, {"x": np.float32(1.5), "bad": math.nan, "arr": np.arange(2)})
    assert json.loads(p.read_text()) == {"x": 1.5, "bad": None, "arr": [0, 1]}

    def failing_save(tmp: str) -> None:
        with open(tmp, "w") as fh:
            fh.write("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        io.atomic_save(failing_save, p, ".json")
    assert json.loads(p.read_text())["x"] == 1.5  # untouched
    assert os.listdir(p.parent) == ["a.json"]
    io.atomic_save(lambda tmp: Path(tmp).write_text("{}"), p, ".json")
    assert p.read_text() == "{}" and os.listdir(p.parent) == ["a.json"]


def test_fingerprint_is_stable_order_free_and_changes_with_the_content():
    a = io.fingerprint({"b": 1, "a": [1.0, 2.0]})
    assert a == io.fingerprint({"a": (1.0, 2.0), "b": np.int64(1)}) and len(a) == 12
    assert a != io.fingerprint({"b": 2, "a": [1.0, 2.0]})
    assert len(io.fingerprint({}, 16)) == 16


def test_jsonl_log_survives_a_line_cut_by_an_interruption(tmp_path):
    p = tmp_path / "log.jsonl"
    assert io.read_jsonl(p) == []
    with open(p, "a") as fh:
        io.append_jsonl(fh, {"i": 0, "v": math.inf})
        io.append_jsonl(fh, {"i": 1, "v": np.float64(2.0)})
        fh.write('{"i": 2, "v"')  # cut
    assert io.read_jsonl(p) == [{"i": 0, "v": None}, {"i": 1, "v": 2.0}]


def test_simple_agents_have_one_home_and_take_single_and_batched_observations():
    from dopcbf_gym.agents import simple
    from dopcbf_gym.agents.rl import RandomPolicy
    from dopcbf_gym.evaluation import FullThrottle
    from dopcbf_gym.sweep import jobs

    assert RandomPolicy is simple.RandomPolicy and FullThrottle is simple.FullThrottle
    assert jobs.POLICIES == simple.SIMPLE_POLICIES
    one, batch = np.zeros(5, np.float32), np.zeros((4, 5), np.float32)
    for name in simple.SIMPLE_POLICIES:
        pol = simple.make_simple_policy(name, seed=3)
        assert pol(one).shape == (1,) and pol(batch).shape == (4, 1)
    assert np.all(simple.FullThrottle()(batch) == 1.0) and np.all(simple.make_simple_policy("zero")(one) == 0.0)
    r1, r2 = simple.RandomPolicy(7), simple.RandomPolicy(7)
    a = r1(batch)
    assert np.array_equal(a, r2(batch)) and np.all(np.abs(a) <= 1.0) and len(np.unique(a)) == 4
    # the same stream as a numpy generator of that seed (the sweep and highway results depend on it)
    assert np.array_equal(
        simple.RandomPolicy([5, 2718])(one), np.random.default_rng([5, 2718]).uniform(-1, 1, 1).astype(np.float32)
    )
    with pytest.raises(ValueError, match="policy"):
        simple.make_simple_policy("greedy")


def test_markdown_table_alignment_and_separator_styles():
    from dopcbf_gym.io import markdown_row, markdown_table

    head, rows = ["name", "n", "x"], [["a", 1, 2.5], ["long name", 10, "-"]]
    assert (
        markdown_table(head, rows) == "| name | n | x |\n| --- | ---: | ---: |\n| a | 1 | 2.5 |\n| long name | 10 | - |"
    )
    assert markdown_table(head, rows, right=False).splitlines()[1] == "| --- | --- | --- |"
    assert markdown_table(head, rows, [True, False, True]).splitlines()[1] == "| ---: | --- | ---: |"
    assert markdown_table(head, rows, right=False, tight=True).splitlines()[1] == "|---|---|---|"
    assert markdown_table(head, rows, right=False, pad_first=True).splitlines() == [
        "| name      | n | x |",
        "| --------- | --- | --- |",
        "| a         | 1 | 2.5 |",
        "| long name | 10 | - |",
    ]
    assert markdown_table(head, []) + "\n" + markdown_row(rows[0]) == markdown_table(head, rows[:1])
    with pytest.raises(ValueError, match="2 cells"):
        markdown_table(head, [["a", 1]])
