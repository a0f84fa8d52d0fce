"""Train a task's agents and evaluate every row on its held-out scenarios.

:func:`train_all` trains each :data:`~dopcbf_gym.rl_benchmark.spec.VARIANTS` entry for every seed into
``<runs>/<task>/<variant>_s<seed>`` (finished runs are skipped, interrupted ones resume from their
newest checkpoint; locally or on Ray, through :func:`dopcbf_gym.parallel.map_jobs`).
:func:`evaluate_all` evaluates every row on ``roads`` held-out episodes per scenario (seeds disjoint
from training) and on the task's extra scenarios, in worker processes.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from dopcbf_gym.parallel import one_thread_workers
from dopcbf_gym.rl_benchmark.spec import VARIANT_BY_NAME, VARIANTS, Row, Variant
from dopcbf_gym.rl_benchmark.task import Task, get_task

HELDOUT_SEED_BASE = 1_000_000  # = dopcbf_gym.agents.rl.EVAL_SEED_BASE: training seeds never reach it


def heldout_seeds(n: int) -> list[int]:
    """Seeds of the ``n`` held-out episodes of every scenario (disjoint from every training seed)."""
    return [HELDOUT_SEED_BASE + j for j in range(n)]


def task_dir(root: Path, task: Task) -> Path:
    return Path(root) / task.name


def train_jobs(
    task: Task, runs_dir: Path, seeds: Sequence[int], timesteps: int | None, variants: Sequence[Variant] = VARIANTS
) -> list[dict[str, Any]]:
    return [
        {"run_dir": str(task_dir(runs_dir, task) / v.run_name(sd)), "config": task.train_config(v, sd, timesteps)}
        for v in variants
        for sd in seeds
    ]


def train_all(
    jobs: Sequence[dict[str, Any]], workers: int = 2, backend: str = "local", address: str | None = None
) -> list[dict[str, Any]]:
    """Train every job (resumable; finished runs are skipped) on ``backend``; one record per run."""
    from dopcbf_gym.agents import rl

    return rl.train_many(jobs, workers=workers, backend=backend, address=address)


def has_policy(run_dir: Path) -> bool:
    from dopcbf_gym.agents.policies import ACTOR_FILE

    return (run_dir / ACTOR_FILE).exists() or (run_dir / "model.zip").exists()


def missing_runs(task: Task, policies_dir: Path, rows: Sequence[Row], seeds: Sequence[int]) -> list[str]:
    names = {VARIANT_BY_NAME[r.agent].run_name(sd) for r in rows if r.learned for sd in seeds}
    d = task_dir(policies_dir, task)
    return sorted(f"{task.name}/{n}" for n in names if not has_policy(d / n))


def make_policy(task: Task, row: Row, seed: int, policies_dir: Path) -> Any:
    """The agent of ``row`` (for a learned row: its run of ``seed``) as a batched policy."""
    if row.learned:
        from dopcbf_gym.agents.policies import load_policy

        return load_policy(task_dir(policies_dir, task) / VARIANT_BY_NAME[row.agent].run_name(seed))
    return task.make_agent(row.agent)


def _eval_job(job: dict[str, Any]) -> dict[str, Any]:
    """Worker: one row (every training seed at once, stacked) on every scenario and extra scenario."""
    from dopcbf_gym.evaluation import StackedPolicy

    task = get_task(job["task"])
    row = task.row_by_key[job["row"]]
    train_seeds = job["train_seeds"]
    policies = Path(job["policies_dir"])
    members = [make_policy(task, row, sd, policies) for sd in (train_seeds if row.learned else train_seeds[:1])]
    t0 = time.perf_counter()
    out = []
    plan = [(sc, job["seeds"]) for sc in task.scenarios]
    if job.get("extra", True):
        plan += [(sc, task.extra_seeds(sc)) for sc in task.extra_scenarios]
    for scenario, seeds in plan:
        n = len(seeds)
        policy = members[0] if len(members) == 1 else StackedPolicy(members, n)
        res = task.evaluate(policy, list(seeds) * len(members), row.deploy, scenario, job.get("safety"))
        for i, s in enumerate(res):
            s.update(row=job.get("tag", row.key), seed=train_seeds[i // n], scenario=scenario)
            out.append(s)
    return {"summaries": out, "wall_s": time.perf_counter() - t0, "steps": sum(s["steps"] for s in out)}


def eval_jobs(
    task: Task, rows: Sequence[Row], seeds: Sequence[int], policies_dir: Path, roads: int
) -> list[dict[str, Any]]:
    """One job per row: ``roads`` held-out episodes per scenario (a learned row: each seed's policy; a
    classical one: once)."""
    return [
        {
            "task": task.name,
            "row": r.key,
            "train_seeds": list(seeds) if r.learned else [0],
            "policies_dir": str(policies_dir),
            "seeds": heldout_seeds(roads),
        }
        for r in rows
    ]


def evaluate_all(
    jobs: Sequence[dict[str, Any]], workers: int = 2, progress: Callable[[int, int], None] | None = None
) -> dict[str, dict[str, Any]]:
    """Run evaluation jobs (of any tasks) in one pool; per task: its summaries (in row, seed, scenario,
    episode order), evaluated env steps and worker seconds."""
    jobs = sorted(jobs, key=lambda t: -len(t["train_seeds"]))  # the long ones first
    out: dict[str, dict[str, Any]] = {}
    done = 0

    def take(job: dict[str, Any], res: dict[str, Any]) -> None:
        nonlocal done
        rec = out.setdefault(job["task"], {"summaries": [], "steps": 0, "cpu_s": 0.0})
        rec["summaries"].extend(res["summaries"])
        rec["steps"] += res["steps"]
        rec["cpu_s"] += res["wall_s"]
        done += 1
        if progress is not None:
            progress(done, len(jobs))

    if workers == 1:
        for j in jobs:
            take(j, _eval_job(j))
    else:
        with one_thread_workers(), ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
            futures = {ex.submit(_eval_job, j): j for j in jobs}
            for fut in as_completed(futures):
                take(futures[fut], fut.result())
    for name, rec in out.items():
        order = {r.key: i for i, r in enumerate(get_task(name).rows)}
        rec["summaries"].sort(
            key=lambda s: (order.get(s["row"], len(order)), s["row"], s["seed"], s["scenario"], s["episode_seed"])
        )
    return out


__all__ = [
    "eval_jobs",
    "evaluate_all",
    "has_policy",
    "heldout_seeds",
    "make_policy",
    "missing_runs",
    "train_all",
    "train_jobs",
]
