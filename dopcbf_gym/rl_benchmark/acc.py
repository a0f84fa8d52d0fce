"""The ACC task: held-out random graded roads crossed with three leaders, and the paper's three-section road.

Classical agents: IDM (highway-env's parameters) and the paper's nominal CLF-QP, each with and without
DOp-CBF, and the saturating agent (full throttle) behind DOp-CBF. All filters use
:data:`FILTER_GAINS`, the gains certified for every road generator the package ships, in training
and deployment.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from dopcbf_gym.io import markdown_table
from dopcbf_gym.rl_benchmark.spec import Row
from dopcbf_gym.rl_benchmark.task import Task, gains_dict
from dopcbf_gym.systems.acc import CBFGains

#: held-out scenarios: random graded roads crossed with these leaders (``leader=`` of the env)
LEADERS = ("constant", "braking", "hwfet")
#: the filters' gains, in training and deployment (certified for the shipped road generators)
FILTER_GAINS = CBFGains.certified()
TTC_CAP_S = 100.0  # an episode that never closes in has TTC = inf; capped for the statistics


class ACCTask(Task):
    name = "acc"
    label = "ACC on graded roads"
    env_id = "dopcbf_gym/GradedACC-v0"
    system = "acc"
    episode_steps = 1000
    cost_limit = 25.0  # violating steps per 1000-step episode (OmniSafe's default limit)
    # the Lagrangian rows need more than the others' 1M steps: at 1M both laws' multipliers were still rising
    # (PID-Lagrangian ended at 1.17 of the limit over 5 seeds, PPO-Lagrangian at 3.78)
    lagrangian_timesteps = 2_000_000
    scenarios = LEADERS
    scenario_label = "leader"
    extra_scenarios = ("three_section",)
    classical_rows = (
        Row("idm", "IDM (highway-env parameters), no filter", "idm", "none"),
        Row("idm+dopcbf", "IDM + DOp-CBF", "idm", "dopcbf"),
        Row("nominal", "nominal CLF-QP, no filter", "nominal", "none"),
        Row("nominal+dopcbf", "nominal CLF-QP + DOp-CBF (the paper's controller)", "nominal", "dopcbf"),
        Row("full_throttle+dopcbf", "full throttle + DOp-CBF (saturating agent)", "full_throttle", "dopcbf"),
    )
    saturating_row = "full_throttle+dopcbf"
    classical_row = "nominal+dopcbf"
    safety_columns = (
        ("violation_episodes_pct", "episodes with a violation [%]", "{:.1f}"),
        ("violation_time_share", "violation time share", "{:.3f}"),
        ("collision_episodes_pct", "episodes with a collision [%]", "{:.1f}"),
        ("min_ttc_s", "min TTC [s]", "{:.1f}"),
        ("intervention_rate", "intervention rate", "{:.3f}"),
        ("infeasible_steps", "infeasible steps", "{:.0f}"),
    )
    efficiency_columns = (
        ("mean_return", "return", "{:.0f}"),
        ("speed_ratio_to_leader", "speed / leader's", "{:.3f}"),
        ("headway_median_s", "median headway [s]", "{:.2f}"),
        ("headway_under_1s_share", "headway < 1 s share", "{:.3f}"),
        ("mean_gap", "mean gap [m]", "{:.1f}"),
        ("rms_jerk", "RMS jerk [m/s^3]", "{:.3f}"),
    )
    bar_panels = (
        ("violation_time_share", "violation time share"),
        ("collision_episodes_pct", "episodes with a collision [%]"),
        ("intervention_rate", "intervention rate"),
        ("mean_return", "return"),
        ("rms_jerk", "RMS jerk [m/s^3]"),
    )

    def filter_gains(self) -> Mapping[str, Any]:
        return gains_dict(FILTER_GAINS)

    def make_agent(self, agent: str) -> Any:
        if agent == "idm":
            from dopcbf_gym.agents.idm import IDMPolicy

            return IDMPolicy()
        if agent == "nominal":
            from dopcbf_gym.agents.nominal import BatchedNominalPolicy

            return BatchedNominalPolicy()
        if agent == "full_throttle":
            from dopcbf_gym.agents.simple import FullThrottle

            return FullThrottle()
        raise ValueError(f"unknown ACC agent {agent!r}")

    def evaluate(
        self, policy: Any, seeds: Sequence[int], layer: str, scenario: str, safety: Mapping[str, Any] | None = None
    ) -> list[dict[str, Any]]:
        from dopcbf_gym.evaluation import evaluate_batched

        sections = None
        if scenario == "three_section":
            from dopcbf_gym.roads import three_section_road

            env_kwargs: dict[str, Any] = {"env_preset": "paper", "road": "three_section"}
            sections = dict(three_section_road().sections)
        else:
            env_kwargs = {"leader": scenario}
        if safety and layer != "none":
            env_kwargs.update(safety)  # filter keys (smoothing, ...): the vector env routes them to the filter
        return evaluate_batched(
            policy, list(seeds), layer, env_kwargs=env_kwargs, gains=FILTER_GAINS, sections=sections
        )

    def aggregate(self, summaries: Sequence[Mapping[str, Any]]) -> dict[str, float]:
        a = super().aggregate(summaries)
        if a:
            a["min_ttc_s"] = min(a["min_ttc_s"], TTC_CAP_S)
        return a

    def extra_tables(self, st: Mapping[str, Any], rows: Sequence[Row]) -> list[tuple[str, str]]:
        return [
            ("By leader (pooled over training seeds)", per_leader_table(st, rows)),
            (
                "Three-section road (the paper's road and constant leader; one episode per training seed)",
                three_section_table(st, rows),
            ),
        ]

    def claims(self, st: Mapping[str, Any], roads: int) -> list[dict[str, Any]]:
        from dopcbf_gym.rl_benchmark.report import Claims, differs

        c = Claims(roads)
        un, sh = st.get("ppo_none"), st.get("ppo_dopcbf_pen")
        if un:
            rates = {ld: un["per_scenario"][ld]["collision_episodes_pct"] for ld in LEADERS}
            c.add(
                "Unshielded PPO collides in under 5 % of held-out episodes, with every kind of leader",
                ", ".join(f"{ld} {r:.1f} %" for ld, r in rates.items()),
                all(r < 5.0 for r in rates.values()),
            )
        if sh:
            p = sh["pooled"]
            c.add(
                "... and keeps at least 0.8 of the leader's mean speed (the penalised shielded agent)",
                f"{p['speed_ratio_to_leader']:.3f}",
                p["speed_ratio_to_leader"] >= 0.8,
            )
            for key in (self.classical_row, self.saturating_row):
                other = st.get(key)
                if other:
                    q = other["pooled"]
                    c.add(
                        f"The penalised shielded agent's row is not the {self.row_by_key[key].label} row "
                        "(return, mean gap or RMS jerk differ in the third digit)",
                        f"return {p['mean_return']:.1f} vs {q['mean_return']:.1f}, gap {p['mean_gap']:.2f} vs "
                        f"{q['mean_gap']:.2f} m, jerk {p['rms_jerk']:.4f} vs {q['rms_jerk']:.4f}",
                        differs(p, q, ("mean_return", "mean_gap", "rms_jerk")),
                    )
        return c.out


def per_leader_table(st: Mapping[str, Any], rows: Sequence[Row]) -> str:
    head = ["agent"] + [
        f"{ld}: {c}" for ld in LEADERS for c in ("collisions [%]", "violations [%]", "interv.", "speed ratio")
    ]
    body = []
    for row in rows:
        if row.key not in st:
            continue
        cells = []
        for ld in LEADERS:
            a = st[row.key]["per_scenario"][ld]
            cells += [
                f"{a['collision_episodes_pct']:.1f}",
                f"{a['violation_episodes_pct']:.1f}",
                f"{a['intervention_rate']:.3f}",
                f"{a['speed_ratio_to_leader']:.3f}",
            ]
        body.append([row.label, *cells])
    return markdown_table(head, body)


def three_section_table(st: Mapping[str, Any], rows: Sequence[Row]) -> str:
    cols = (
        ("violation_episodes_pct", "{:.0f}"),
        ("collisions", "{:d}"),
        ("min_h_true", "{:.2f}"),
        ("mean_gap", "{:.1f}"),
        ("rms_jerk", "{:.3f}"),
        ("intervention_rate", "{:.3f}"),
    )
    head = [
        "agent",
        "episodes",
        "episodes with a violation [%]",
        "collisions",
        "min h_true [m]",
        "mean gap [m]",
        "RMS jerk [m/s^3]",
        "intervention rate",
    ]
    body = []
    for row in rows:
        a = st.get(row.key, {}).get("extra", {}).get("three_section")
        if a:
            cells = [("-" if isinstance(a[k], float) and math.isnan(a[k]) else f.format(a[k])) for k, f in cols]
            body.append([row.label, a["episodes"], *cells])
    return markdown_table(head, body)


TASK = ACCTask()

__all__ = ["FILTER_GAINS", "LEADERS", "TASK", "ACCTask", "per_leader_table", "three_section_table"]
