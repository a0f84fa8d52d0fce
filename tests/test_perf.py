"""``dopcbf perf``'s CartPole reference, targets, training-time share and kernel compile timing.

No timing is asserted (the machine is noisy): the tests feed known timings through the
bookkeeping, or check properties that hold at any speed.
"""

from __future__ import annotations

import math
import textwrap
import time

import numpy as np
import pytest

from dopcbf_gym import perf
from dopcbf_gym.perf import Target, cases, compile_time, format_table, ppo, summary, target_rows, timing
from dopcbf_gym.perf.compile_time import NO_KERNEL


def _scripted(values: dict[str, list[float]]):
    """A step timer that returns ``values[name][r]`` [s] on the ``r``-th call for env ``name``."""
    calls: dict[str, int] = {}

    def per_step(env, steps, action):
        calls[env] = calls.get(env, 0) + 1
        return values[env][calls[env] - 1]

    return per_step


def test_scalar_ratios_to_cartpole_are_paired_per_repeat(monkeypatch):
    cart = [10e-6, 20e-6, 40e-6]
    acc = {"make_closed_form": [30e-6, 20e-6, 40e-6]}  # 3, 1, 1: median 1, not 30/20 = 1.5
    names = ("env_raw", "env_make", "wrapped_osqp", "wrapped_closed_form", "make_closed_form")
    values = {"cartpole": cart, **{n: acc.get(n, [5e-6, 5e-6, 5e-6]) for n in names}}
    import gymnasium as gym

    monkeypatch.setattr(gym, "make", lambda env_id: "cartpole" if env_id == timing.REFERENCE_ENV else env_id)
    makers = {n: (lambda n=n: n) for n in names}
    out = cases.bench_scalar(repeats=3, steps=1, makers=makers, step_time=_scripted(values))
    r = out["ratio_to_cartpole"]["make_closed_form"]
    assert (r["median"], r["min"], r["max"]) == pytest.approx((1.0, 1.0, 3.0))
    assert out["cartpole_us"]["samples"] == pytest.approx([10.0, 20.0, 40.0])
    assert set(out["ratio_to_cartpole"]) == set(names)  # every scalar figure, not the reference itself


def test_batched_ratios_to_cartpole_are_paired_per_repeat():
    rows = iter(
        [
            {"cartpole": 10.0, "scalar_osqp": 100.0, "venv_16": 5.0, "engine_16": 2.0},
            {"cartpole": 40.0, "scalar_osqp": 100.0, "venv_16": 8.0, "engine_16": 4.0},
            {"cartpole": 20.0, "scalar_osqp": 100.0, "venv_16": 1.0, "engine_16": 1.0},
        ]
    )
    out = cases.bench_batched(3, (16,), work=1, scalar_steps=1, repeat=lambda sizes, work, scalar_steps: next(rows))
    venv, eng = (out["ratio_to_cartpole"][p]["16"] for p in ("venv", "engine"))
    assert venv["samples"] == pytest.approx([0.5, 0.2, 0.05])
    assert eng["samples"] == pytest.approx([0.2, 0.1, 0.05])
    assert out["speedup_vs_scalar_osqp"]["16"]["median"] == pytest.approx(20.0)


def test_cartpole_and_batched_figures_are_measured_in_the_same_run():
    out = cases.bench_batched(1, (1, 4), work=20, scalar_steps=20)
    assert out["cartpole_us"]["n"] == 1 and out["cartpole_us"]["median"] > 0
    for part in ("venv", "venv_read", "engine"):
        assert set(out["ratio_to_cartpole"][part]) == {"1", "4"}
        assert all(math.isfinite(s["median"]) and s["median"] > 0 for s in out["ratio_to_cartpole"][part].values())
    scalar = cases.bench_scalar(1, 20)
    assert scalar["ratio_to_cartpole"]["make_closed_form"]["median"] > 0


def test_reset_steps_are_told_apart_from_steps_without_one():
    with_reset, without = cases.reset_step_times(4, 8, 18)  # staggered: 4 resets in every 9 steps
    assert len(with_reset) == 8 and len(without) == 10
    out = cases.bench_resets(1, (4,), 1)
    assert out["4"]["ratio"]["median"] > 0 and out["4"]["with_reset_ms"]["n"] == 1


def _ratio(median: float) -> dict:
    return summary([median])


def test_target_table_marks_a_median_above_target_as_not_met():
    t = Target("x", ("batched", "r"), 0.15)
    strict = Target("share", ("ppo", "s"), 0.05, "%", "<")
    res = {"batched": {"r": _ratio(0.16)}, "ppo": {"s": _ratio(0.05)}}
    above, at_strict = target_rows(res, (t, strict))
    assert above["met"] == "no" and above["measured"].startswith("0.160x")
    assert at_strict["met"] == "no" and at_strict["target"] == "< 5.0 %"  # < 5 %: exactly 5 % is not met
    res = {"batched": {"r": _ratio(0.15)}, "ppo": {"s": _ratio(0.049)}}
    assert [r["met"] for r in target_rows(res, (t, strict))] == ["yes", "yes"]


def test_target_table_says_why_a_figure_is_missing():
    rows = {r["figure"]: r for r in target_rows({"compile": {"status": NO_KERNEL}})}
    kernel = [r for f, r in rows.items() if f.startswith("kernel")]
    assert len(kernel) == 2 and all(r["measured"] == NO_KERNEL and r["met"] == "n/a" for r in kernel)
    first = [r for f, r in rows.items() if f.startswith("first filtered step")]
    assert len(first) == 2 and all(r["met"] == "n/a" for r in first)
    others = [r for f, r in rows.items() if not f.startswith(("kernel", "first"))]
    assert others and all(r["measured"] == "not measured" and r["met"] == "n/a" for r in others)


def test_every_issue_target_is_in_the_table():
    paths = {t.path: (t.op, t.bound) for t in perf.TARGETS}
    assert paths[("scalar", "ratio_to_cartpole", "make_closed_form")] == ("<=", 1.5)
    for n, bound in (("1", 1.0), ("16", 0.15), ("1024", 0.04)):
        assert paths[("batched", "ratio_to_cartpole", "venv", n)] == ("<=", bound)  # the user's path, full info
    for n in ("16", "1024"):
        assert paths[("resets", n, "ratio")] == ("<=", 2.0)
    assert paths[("compile", "first_step_scalar_s")] == paths[("compile", "first_step_vector_s")] == ("<=", 1.5)
    assert paths[("compile", "compile_s")] == ("<=", 5.0) and paths[("compile", "load_s")] == ("<=", 0.3)
    assert paths[("ppo", "batched_dopcbf_steps_per_s")] == (">=", 30_000)
    assert paths[("ppo", "batched_dopcbf_env_share")] == ("<", 0.05)
    assert not any(p[1] == "ratio_to_cartpole" and p[2] == "engine" for p in paths)  # the engine: a diagnostic


class _SleepyVecEnv:
    """Just enough of an SB3 VecEnv for the timing wrapper: every call sleeps ``dt``."""

    num_envs = 1
    render_mode = None

    def __init__(self, dt: float):
        from gymnasium import spaces

        self.dt = dt
        self.observation_space = spaces.Box(-1.0, 1.0, (1,))
        self.action_space = spaces.Box(-1.0, 1.0, (1,))

    def get_attr(self, name, indices=None):
        return [getattr(self, name)]

    def reset(self):
        time.sleep(self.dt)
        return np.zeros((1, 1))

    def step_async(self, actions):
        time.sleep(self.dt)

    def step_wait(self):
        time.sleep(self.dt)
        return np.zeros((1, 1)), np.zeros(1), np.zeros(1, bool), [{}]


def test_timed_vecenv_sums_the_time_inside_the_env():
    vec = ppo.timed_vecenv(_SleepyVecEnv(0.01))
    assert vec.env_seconds == 0.0
    vec.reset()
    vec.step(np.zeros((1, 1)))  # step_async + step_wait
    assert vec.env_seconds >= 0.03  # sleep lasts at least dt: a lower bound, not a speed assertion


def test_training_share_is_a_fraction_of_learn_time():
    hp = {**ppo.shipped_config(), "n_envs": 4, "n_steps": 16, "batch_size": 32, "n_epochs": 1}
    run = ppo.train_once("dopcbf", 1, hp)
    assert 0.0 < run["env_share"] < 1.0 and run["steps_per_s"] > 0


def test_training_table_lists_each_case_with_its_share():
    s = summary([0.25, 0.5])
    res = {f"{k}_steps_per_s": summary([1000.0]) for k in perf.report.TRAIN_LABELS}
    res.update({f"{k}_env_share": s for k in perf.report.TRAIN_LABELS})
    res["config"] = {"n_envs": 64, "n_steps": 128, "batch_size": 1024, "n_epochs": 5, "total_steps": 32768}
    table = format_table({"ppo": res})
    for label in perf.report.TRAIN_LABELS.values():
        assert f"| {label}" in table
    assert "37.5 % [25.0 %, 50.0 %]" in table and "batch 1024" in table


def test_compile_time_is_not_available_without_the_kernel(monkeypatch):
    out = compile_time.bench_compile(1, "dopcbf_gym._no_such_kernel", first_steps=False)
    assert out["status"] == NO_KERNEL and "first_s" not in out and "cached_s" not in out
    assert out["import_s"]["median"] > 0  # import dopcbf_gym is timed anyway
    assert f"| {NO_KERNEL} |" in format_table({"compile": out})


def _fake_kernel(tmp_path, monkeypatch, body: str) -> None:
    (tmp_path / "fake_kernel.py").write_text(textwrap.dedent(body))
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))


def test_compile_then_cached_load_share_one_fresh_cache_dir(tmp_path, monkeypatch):
    log = tmp_path / "log.txt"
    _fake_kernel(
        tmp_path,
        monkeypatch,
        f"""
        import os, time
        def warmup():
            cache = os.environ["DOPCBF_CACHE_DIR"]
            state = "filled" if os.listdir(cache) else "empty"
            open(os.path.join(cache, "kernel.bin"), "w").close()
            with open({str(log)!r}, "a") as fh:
                fh.write(state + " " + cache + "\\n")
            time.sleep(0.2)
        """,
    )
    out = compile_time.bench_compile(1, "fake_kernel", first_steps=False)
    assert out["status"] == "measured"
    (first, d1), (second, d2) = (line.split() for line in log.read_text().splitlines())
    assert (first, second) == ("empty", "filled") and d1 == d2
    assert out["first_s"]["median"] >= 0.2 and out["cached_s"]["median"] >= 0.2  # warmup() is inside the timed span
    assert 0.2 <= out["compile_s"]["median"] <= out["first_s"]["median"]  # and timed on its own


def test_a_kernel_that_names_its_parts_is_timed_part_by_part(tmp_path, monkeypatch):
    log = tmp_path / "log.txt"
    _fake_kernel(
        tmp_path,
        monkeypatch,
        f"""
        import time
        WARMUP_PARTS = ("b", "a")
        def warmup(parts=WARMUP_PARTS):
            with open({str(log)!r}, "a") as fh:
                fh.write(" ".join(parts) + "\\n")
            time.sleep(sum({{"a": 0.05, "b": 0.25}}[p] for p in parts))
        """,
    )
    out = compile_time.bench_compile(1, "fake_kernel", first_steps=False)
    assert log.read_text().split() == ["b", "a", "b", "a"]  # one call a part, in order, compiling then loading
    for key, total in (("compile_parts_s", "compile_s"), ("load_parts_s", "load_s")):
        parts = {p: x["median"] for p, x in out[key].items()}
        assert list(parts) == ["b", "a"] and 0.25 <= parts["b"] < 0.25 + 0.15 and 0.05 <= parts["a"] < 0.05 + 0.15
        assert sum(parts.values()) <= out[total]["median"] < sum(parts.values()) + 0.1
    table = format_table({"compile": out})
    rows = [line for line in table.splitlines() if "of it `warmup((" in line]
    assert len(rows) == 4 and "('b',)" in rows[0] and "('a',)" in rows[1]


def test_a_failing_kernel_is_reported_not_raised(tmp_path, monkeypatch):
    _fake_kernel(tmp_path, monkeypatch, "def warmup():\n    raise RuntimeError('no compiler')\n")
    out = compile_time.bench_compile(1, "fake_kernel", first_steps=False)
    assert out["status"].startswith("failed") and "no compiler" in out["status"]
    rows = [r for r in target_rows({"compile": out}) if r["figure"].startswith("kernel")]
    assert all(r["met"] == "n/a" and r["measured"].startswith("failed") for r in rows)
    assert out["import_s"]["median"] > 0  # the package's import time is not lost with the kernel


def test_a_kernel_outside_its_package_directory_counts_as_absent(tmp_path, monkeypatch):
    # the editable install's finder can serve a submodule from another checkout; a package
    # whose __path__ reaches outside its directory stands in for it here
    other = tmp_path / "other"
    (tmp_path / "fakepkg").mkdir()
    other.mkdir()
    (tmp_path / "fakepkg" / "__init__.py").write_text(f"__path__.append({str(other)!r})\n")
    (other / "kernel.py").write_text("def warmup():\n    pass\n")
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    assert timing.child_seconds("fakepkg.kernel", "warmup", str(tmp_path)) is None
    (tmp_path / "fakepkg" / "kernel.py").write_text("def warmup():\n    pass\n")
    assert timing.child_seconds("fakepkg.kernel", "warmup", str(tmp_path)) is not None


def test_the_doc_has_date_load_repeats_reference_and_every_section():
    s = summary([1.0, 2.0])
    res = {
        "meta": {"time_utc": "2026-01-02T03:04:05Z", "cpu_count": 2, "load_avg": [1.0, 2.0, 3.0], "repeats": 5},
        "scalar": {
            k: s
            for k in ("cartpole_us", "env_raw_us", "env_make_us", "wrapper_overhead_osqp_us")
            + ("wrapper_overhead_closed_form_us", "wrapped_osqp_us", "make_closed_form_us")
        },
        "compile": {
            "module": "dopcbf_gym.kernel",
            "status": "measured",
            "first_s": s,
            "cached_s": s,
            "compile_s": s,
            "load_s": s,
            "import_s": s,
        },
    }
    res["scalar"]["ratio_to_cartpole"] = {"make_closed_form": s}
    table = format_table(res)
    assert "2026-01-02T03:04:05Z" in table and "1.0, 2.0, 3.0" in table and "5 repeats" in table
    assert "CartPole-v1" in table
    for head in ("### Targets", "### Figures", "### Compile"):
        assert head in table
    row = next(line for line in table.splitlines() if "gym.make env + closed-form filter / CartPole step" in line)
    assert row.endswith("| 1.500 [1.000, 2.000] |")
