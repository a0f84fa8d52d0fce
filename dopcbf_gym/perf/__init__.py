"""``dopcbf perf``: speed as users meet it, each figure beside a CartPole-v1 step timed in the same run.

Every figure is measured ``repeats`` times and reported as median, min and max; every ratio is a ratio of
two figures measured side by side in the same repeat (paired), then summarised the same way. The modules:
:mod:`~dopcbf_gym.perf.timing` (summaries, step loops, fresh interpreters), :mod:`~dopcbf_gym.perf.cases`
(the scalar env and wrapper, the vector env through ``gym.make_vec`` with the full info, steps with resets,
the many-road study), :mod:`~dopcbf_gym.perf.compile_time` (a new user's first step, compiling and loading
the kernels), :mod:`~dopcbf_gym.perf.ppo` (PPO with the shipped hyperparameters) and
:mod:`~dopcbf_gym.perf.report` (the targets and the tables). :func:`run_benchmarks` returns a JSON-ready
dict; :func:`format_table` prints it. (Not the RL benchmark ``dopcbf benchmark``: this measures speed only.)
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from dopcbf_gym.io import atomic_write_json
from dopcbf_gym.perf.cases import load_study
from dopcbf_gym.perf.report import TARGETS, Target, format_table, target_rows
from dopcbf_gym.perf.timing import summary

FIGURES = ("scalar", "batched", "resets", "ppo", "compile", "study", "curves")
DEFAULT_FIGURES = ("scalar", "batched", "resets", "ppo", "compile", "study")
#: the benchmark's JSON writer is the project's one
write_json_atomic = atomic_write_json


def _meta(repeats: int, quick: bool) -> dict[str, Any]:
    import gymnasium

    from dopcbf_gym.perf.timing import load_avg

    return {
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "gymnasium": gymnasium.__version__,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_avg": load_avg(),
        "repeats": repeats,
        "quick": quick,
    }


def _jobs(
    repeats: int, quick: bool, out_dir: str, study: Callable[..., Any] | None, study_kwargs: dict[str, Any] | None
) -> dict[str, Callable[[], Any]]:
    """Each figure's measurement at the full or the ``quick`` sizes."""
    from dopcbf_gym.perf import cases, compile_time, ppo

    few = 1 if quick else max(1, min(repeats, 3))
    return {
        "scalar": lambda: cases.bench_scalar(repeats, 300 if quick else 3000),
        "batched": lambda: cases.bench_batched(
            repeats, (1, 16, 1024) if quick else cases.BATCH_SIZES, 500 if quick else 400_000, 300 if quick else 2000
        ),
        "resets": lambda: cases.bench_resets(repeats, (4, 16) if quick else cases.RESET_SIZES, 1 if quick else 2),
        "ppo": lambda: ppo.bench_ppo(1 if quick else repeats, 1 if quick else 4),
        "compile": lambda: compile_time.bench_compile(few),
        "study": lambda: cases.bench_study(
            few, 100 if quick else 1000, 200 if quick else 10_000, study=study, study_kwargs=study_kwargs
        ),
        "curves": lambda: ppo.ppo_curves(out_dir, total_steps=2048 if quick else 40_000),
    }


def run_benchmarks(
    figures: Sequence[str] = DEFAULT_FIGURES,
    repeats: int = 5,
    quick: bool = False,
    out_dir: str = "results/perf",
    progress: bool = True,
    study: Callable[..., Any] | None = None,
    study_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run the chosen figures; ``quick`` shrinks every size and at most 2 repeats (a smoke run,
    not the figures)."""
    from tqdm import tqdm

    from dopcbf_gym.perf.timing import load_avg

    if bad := [f for f in figures if f not in FIGURES]:
        raise ValueError(f"unknown figure {bad[0]!r}; choose from {FIGURES}")
    if not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be an int >= 1, got {repeats!r}")
    repeats = min(repeats, 2) if quick else repeats
    res: dict[str, Any] = {"meta": _meta(repeats, quick)}
    jobs = _jobs(repeats, quick, out_dir, study, study_kwargs)
    from dopcbf_gym._compiling import eager
    from dopcbf_gym.kernel import warmup

    with eager():  # steady state: every kernel compiled before it is timed (compiling is figure (f), elsewhere)
        warmup()
        for f in tqdm(list(figures), desc="perf", disable=not progress):
            res[f] = jobs[f]()
    res["meta"]["load_avg_end"] = load_avg()
    return res


__all__ = [
    "DEFAULT_FIGURES",
    "FIGURES",
    "TARGETS",
    "Target",
    "format_table",
    "load_study",
    "run_benchmarks",
    "summary",
    "target_rows",
    "write_json_atomic",
]
