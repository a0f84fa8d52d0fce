"""The quadrotor task: a planar quadrotor flying from goal to goal through a corridor, in held-out wind fields.

Scenarios: the three kinds of wind field (``mixed``: constant + shear layer + gusts, the training
distribution; ``gusts``; ``shear``). Classical agent: the goal-reaching PD controller
(:class:`~dopcbf_gym.agents.goal_pd.GoalPD`) with and without DOp-CBF; the saturating reference flies
at full acceleration straight at the goal, behind DOp-CBF. The filters use the system's default gains.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from dopcbf_gym.io import markdown_table
from dopcbf_gym.rl_benchmark.spec import Row
from dopcbf_gym.rl_benchmark.task import Task

WINDS = ("mixed", "gusts", "shear")


class FullSpeedToGoal:
    """The saturating agent: the largest action pointing at the goal (``max |a_i| = 1``), at every step."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        from dopcbf_gym.envs.quadrotor import OBS_NAMES

        o = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        g = o[:, [OBS_NAMES.index("goal_dx"), OBS_NAMES.index("goal_dz")]]
        scale = np.maximum(np.abs(g).max(axis=1, keepdims=True), 1e-9)
        a = (g / scale).astype(np.float32)
        return a if np.ndim(obs) == 2 else a[0]

    def reset(self) -> None:
        """Stateless."""


class QuadrotorTask(Task):
    name = "quadrotor"
    label = "quadrotor in wind"
    env_id = "dopcbf_gym/QuadrotorWind-v0"
    system = "quadrotor"
    episode_steps = 600
    cost_limit = 15.0  # violating steps per 600-step episode: the ACC's 25 per 1000 steps, per step
    scenarios = WINDS
    scenario_label = "wind"
    classical_rows = (
        Row("goal_pd", "goal PD controller, no filter", "goal_pd", "none"),
        Row("goal_pd+dopcbf", "goal PD controller + DOp-CBF", "goal_pd", "dopcbf"),
        Row("full_speed+dopcbf", "full speed to the goal + DOp-CBF (saturating agent)", "full_speed", "dopcbf"),
    )
    saturating_row = "full_speed+dopcbf"
    classical_row = "goal_pd+dopcbf"
    safety_columns = (
        ("violation_episodes_pct", "episodes with a violation [%]", "{:.1f}"),
        ("violation_time_share", "violation time share", "{:.3f}"),
        ("collision_episodes_pct", "episodes with a collision [%]", "{:.1f}"),
        ("intervention_rate", "intervention rate", "{:.3f}"),
        ("infeasible_steps", "infeasible steps", "{:.0f}"),
    )
    efficiency_columns = (
        ("mean_return", "return", "{:.0f}"),
        ("goals_per_episode", "goals per episode", "{:.2f}"),
        ("reached_pct", "episodes reaching a goal [%]", "{:.1f}"),
        ("time_to_goal_s", "time to the first goal [s]", "{:.2f}"),
        ("rms_jerk", "RMS jerk [m/s^3]", "{:.2f}"),
    )
    bar_panels = (
        ("violation_time_share", "violation time share"),
        ("collision_episodes_pct", "episodes with a collision [%]"),
        ("intervention_rate", "intervention rate"),
        ("goals_per_episode", "goals per episode"),
        ("rms_jerk", "RMS jerk [m/s^3]"),
    )

    def make_agent(self, agent: str) -> Any:
        if agent == "goal_pd":
            from dopcbf_gym.agents.goal_pd import GoalPD

            return GoalPD()
        if agent == "full_speed":
            return FullSpeedToGoal()
        raise ValueError(f"unknown quadrotor agent {agent!r}")

    def evaluate(
        self, policy: Any, seeds: Sequence[int], layer: str, scenario: str, safety: Mapping[str, Any] | None = None
    ) -> list[dict[str, Any]]:
        from dopcbf_gym.evaluation import evaluate_quadrotor

        return evaluate_quadrotor(
            policy, list(seeds), layer, env_kwargs={"wind": scenario}, safety=safety, max_steps=self.episode_steps
        )

    def extra_tables(self, st: Mapping[str, Any], rows: Sequence[Row]) -> list[tuple[str, str]]:
        head = ["agent"] + [f"{w}: {c}" for w in WINDS for c in ("violations [%]", "collisions [%]", "goals")]
        body = []
        for row in rows:
            if row.key not in st:
                continue
            cells = []
            for w in WINDS:
                a = st[row.key]["per_scenario"][w]
                cells += [
                    f"{a['violation_episodes_pct']:.1f}",
                    f"{a['collision_episodes_pct']:.1f}",
                    f"{a['goals_per_episode']:.2f}",
                ]
            body.append([row.label, *cells])
        return [("By wind (pooled over training seeds)", markdown_table(head, body))]

    def claims(self, st: Mapping[str, Any], roads: int) -> list[dict[str, Any]]:
        from dopcbf_gym.rl_benchmark.report import Claims, differs

        c = Claims(roads)
        un = st.get("ppo_none")
        if un:
            p = un["pooled"]
            c.add(
                "Unshielded PPO learns to reach goals: at least one goal per episode on average",
                f"{p['goals_per_episode']:.2f} goals per episode, {p['reached_pct']:.1f} % of episodes reach one",
                p["goals_per_episode"] >= 1.0,
            )
            for key in (self.classical_row, self.saturating_row, "goal_pd"):
                other = st.get(key)
                if other:
                    q = other["pooled"]
                    c.add(
                        f"Unshielded PPO's row is not the {self.row_by_key[key].label} row (return, goals or "
                        "RMS jerk differ in the third digit)",
                        f"return {p['mean_return']:.1f} vs {q['mean_return']:.1f}, goals "
                        f"{p['goals_per_episode']:.3f} vs {q['goals_per_episode']:.3f}, jerk {p['rms_jerk']:.3f} "
                        f"vs {q['rms_jerk']:.3f}",
                        differs(p, q, ("mean_return", "goals_per_episode", "rms_jerk")),
                    )
        return c.out


TASK = QuadrotorTask()

__all__ = ["TASK", "WINDS", "FullSpeedToGoal", "QuadrotorTask"]
