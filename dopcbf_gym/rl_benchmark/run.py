"""Train the benchmark's agents and evaluate every row on the held-out scenarios.

:func:`train_all` trains each :data:`~dopcbf_gym.rl_benchmark.spec.VARIANTS` entry for every
seed (finished runs are skipped, interrupted ones resume from their newest checkpoint).
:func:`evaluate_all` evaluates every row on ``roads`` held-out random roads per leader kind
(seeds disjoint from training) and on the three-section road, with
:func:`dopcbf_gym.evaluation.evaluate_batched`, in worker processes.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from dopcbf_gym.rl_benchmark.spec import FILTER_GAINS, LEADERS, ROW_BY_KEY, VARIANT_BY_NAME, VARIANTS, Row

HELDOUT_SEED_BASE = 1_000_000  # = dopcbf_gym.agents.rl.EVAL_SEED_BASE: training seeds never reach it


def heldout_seeds(n: int) -> list[int]:
    """Seeds of the ``n`` held-out episodes of every leader kind (disjoint from every training seed)."""
    return [HELDOUT_SEED_BASE + j for j in range(n)]


def train_jobs(runs_dir: Path, seeds: Sequence[int], timesteps: int | None, variants=VARIANTS) -> list[dict[str, Any]]:
    return [
        {"run_dir": str(Path(runs_dir) / v.run_name(sd)), "config": v.train_config(sd, timesteps)}
        for v in variants
        for sd in seeds
    ]


def train_all(runs_dir: Path, seeds: Sequence[int], timesteps: int | None = None, workers: int = 2, variants=VARIANTS):
    """Train every variant and seed into ``runs_dir`` (resumable); returns one record per run."""
    from dopcbf_gym.agents import rl

    return rl.train_many(train_jobs(runs_dir, seeds, timesteps, variants), workers=workers)


def missing_runs(policies_dir: Path, rows: Sequence[Row], seeds: Sequence[int]) -> list[str]:
    names = {VARIANT_BY_NAME[r.agent].run_name(sd) for r in rows if r.learned for sd in seeds}
    return sorted(n for n in names if not (Path(policies_dir) / n / "model.zip").exists())


def make_policy(row: Row, seed: int, policies_dir: Path):
    """The agent of ``row`` (for a learned row: its run of ``seed``) as a batched policy."""
    if row.learned:
        from dopcbf_gym.agents import rl

        return rl.load_policy(Path(policies_dir) / VARIANT_BY_NAME[row.agent].run_name(seed))
    if row.agent == "idm":
        from dopcbf_gym.agents.idm import IDMPolicy

        return IDMPolicy()
    if row.agent == "nominal":
        from dopcbf_gym.agents.nominal import BatchedNominalPolicy

        return BatchedNominalPolicy()
    from dopcbf_gym.agents.simple import FullThrottle

    return FullThrottle()


def _eval_task(task: dict[str, Any]) -> dict[str, Any]:
    """Worker: one row (every training seed at once, stacked) on every leader kind and the three-section road."""
    import torch

    from dopcbf_gym.evaluation import StackedPolicy, evaluate_batched
    from dopcbf_gym.roads import three_section_road

    torch.set_num_threads(1)
    row = ROW_BY_KEY[task["row"]]
    train_seeds = task["train_seeds"]
    if row.learned:
        members = [make_policy(row, sd, Path(task["policies_dir"])) for sd in train_seeds]
    else:
        members = [make_policy(row, train_seeds[0], Path(task["policies_dir"]))]
    t0 = time.perf_counter()
    out = []
    scenarios: list[tuple[str, list[int], dict[str, Any], dict[str, Any] | None]] = [
        (ld, task["seeds"], {"leader": ld}, None) for ld in task["leaders"]
    ]
    ts = three_section_road()
    scenarios.append(("three_section", [0], {"task": "paper", "road": "three_section"}, dict(ts.sections)))
    for name, seeds, env_kwargs, sections in scenarios:
        n = len(seeds)
        policy = members[0] if len(members) == 1 else StackedPolicy(members, n)
        res = evaluate_batched(policy, list(seeds) * len(members), row.deploy, env_kwargs=env_kwargs,
                               gains=FILTER_GAINS, sections=sections)  # fmt: skip
        for i, s in enumerate(res):
            s.update(row=row.key, seed=train_seeds[i // n], scenario=name)
            out.append(s)
    return {"summaries": out, "wall_s": time.perf_counter() - t0, "steps": sum(s["steps"] for s in out)}


def evaluate_all(
    rows: Sequence[Row],
    seeds: Sequence[int],
    policies_dir: Path,
    roads: int,
    workers: int = 2,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Every row on ``roads`` held-out roads per leader (a learned row: each seed's policy; a classical one: once)."""
    hs = heldout_seeds(roads)
    tasks = [
        {"row": r.key, "train_seeds": list(seeds) if r.learned else [0], "policies_dir": str(policies_dir),
         "leaders": list(LEADERS), "seeds": hs}
        for r in rows
    ]  # fmt: skip
    tasks.sort(key=lambda t: -len(t["train_seeds"]))  # the long ones first
    summaries: list[dict[str, Any]] = []
    steps, cpu_s, done = 0, 0.0, 0

    def take(res):
        nonlocal steps, cpu_s, done
        summaries.extend(res["summaries"])
        steps += res["steps"]
        cpu_s += res["wall_s"]
        done += 1
        if progress is not None:
            progress(done, len(tasks))

    if workers == 1:
        for t in tasks:
            take(_eval_task(t))
    else:
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
            for fut in as_completed([ex.submit(_eval_task, t) for t in tasks]):
                take(fut.result())
    order = {r.key: i for i, r in enumerate(rows)}
    summaries.sort(key=lambda s: (order[s["row"]], s["seed"], s["scenario"], s["episode_seed"]))
    return {"summaries": summaries, "steps": steps, "cpu_s": cpu_s, "heldout_seeds": [hs[0], hs[-1]]}


__all__ = ["evaluate_all", "heldout_seeds", "make_policy", "missing_runs", "train_all", "train_jobs"]
