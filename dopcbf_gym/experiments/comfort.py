"""Where is DOp-CBF smoother than DO-CBF? An ablation of the paper's comfort claim.

The paper reports that DOp-CBF lowers the RMS of du/dt against DO-CBF by 11.96 % on the
three-section road and 22.73 % over 1,000 random roads. The project measures the opposite
sign on its consistent model. This ablation runs DO-CBF and DOp-CBF, with the paper's nominal
CLF controller, at the paper's setting and with one factor changed at a time:

| axis | values (paper's first) | why it matters |
| --- | --- | --- |
| `leader` | `v_lead = 20 < v_ref = 25` m/s; `v_ref = v_lead = 20` m/s (the car is not pushed against the barrier) | DOp-CBF's smaller gap only matters while the barrier is active |
| `sigma` | 5; 0.5; 50; 500 | weight of the observer-error term in `iota` |
| `gains` | `paper` (omega = 0); `certified` (omega(v)) | the disturbance-rate bound in `iota` |
| `clf_p` | 1000; 10 | the CLF slack weight: how hard the nominal controller pulls towards `v_ref` |

(the full factorial grid costs 6x as much), and reports, per setting, the improvement ``100 (rms_DO - rms_DOp) / rms_DO`` [%] on the
three-section road and its mean and share of roads > 0 over random roads (batched, as
:func:`~dopcbf_gym.experiments.batch.simulate_batch`). Not covered: a braking leader (the
batched study drives the paper's constant one).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from dopcbf_gym.experiments.batch import summarize_batch
from dopcbf_gym.experiments.runner import ExperimentConfig
from dopcbf_gym.io import markdown_table
from dopcbf_gym.metrics import improvement_pct
from dopcbf_gym.roads import RoadProfile
from dopcbf_gym.systems.acc import DesignEnvelope, preset_gains

#: leader scenario -> (leader speed, v_ref) [m/s]
LEADERS = {"v_lead 20 < v_ref 25 (paper)": (20.0, 25.0), "v_ref = v_lead = 20": (20.0, 20.0)}
#: the axes, the paper's value first
AXES = {
    "leader": tuple(LEADERS),
    "sigma": (5.0, 0.5, 50.0, 500.0),
    "gains": ("paper", "certified"),
    "clf_p": (1000.0, 10.0),
}


def grid() -> list[dict[str, Any]]:
    """The paper's setting, then each axis's other values with the rest at the paper's."""
    base = {k: v[0] for k, v in AXES.items()}
    points = [dict(base)]
    for axis, values in AXES.items():
        points += [{**base, axis: v} for v in values[1:]]
    return points


#: the paper's figures [%]
PAPER_THREE_SECTION_PCT, PAPER_RANDOM_PCT = 11.96, 22.73


def ablation(
    experiment: ExperimentConfig, three_section: RoadProfile, random_roads: list[RoadProfile]
) -> list[dict[str, Any]]:
    """One row per grid point (see the module docstring), JSON-ready."""
    env = DesignEnvelope.for_model(experiment.params)
    roads = [three_section, *random_roads]
    rows = []
    for point in grid():
        leader, sigma, gname, p = point["leader"], point["sigma"], point["gains"], point["clf_p"]
        v_lead, v_ref = LEADERS[leader]
        gains = preset_gains(gname, env, base=experiment.gains.replace(sigma=sigma), g=experiment.params.g)
        clf = replace(experiment.clf, v_ref=v_ref, p=p)
        rms = {}
        for layer in ("docbf", "dopcbf"):
            exp = experiment.replace(layer=layer, clf=clf, leader_speed=v_lead, initial_speed=v_lead)
            rms[layer] = np.array([s["rms_jerk"] for s in summarize_batch(exp, roads, gains)])
        imp = improvement_pct(rms["docbf"], rms["dopcbf"])
        rows.append(
            {
                "leader": leader,
                "sigma": sigma,
                "gains": gname,
                "clf_p": p,
                "three_section_pct": float(imp[0]),
                "random_mean_pct": float(np.nanmean(imp[1:])) if len(imp) > 1 else float("nan"),
                "random_smoother_share": float(np.mean(imp[1:] > 0.0)) if len(imp) > 1 else float("nan"),
                "random_roads": len(random_roads),
            }
        )
    return rows


def markdown(rows: list[dict[str, Any]]) -> str:
    """The generated table, and a line on where the paper's sign (DOp-CBF smoother) appears."""
    head = [
        "leader",
        "sigma",
        "gains",
        "CLF weight p",
        "three-section [%]",
        "random roads: mean [%]",
        "random roads smoother",
    ]
    body = [
        [
            r["leader"],
            f"{r['sigma']:g}",
            r["gains"],
            f"{r['clf_p']:g}",
            f"{r['three_section_pct']:+.1f}",
            f"{r['random_mean_pct']:+.1f}",
            f"{100 * r['random_smoother_share']:.0f} %",
        ]
        for r in rows
    ]
    smoother = [r for r in rows if r["three_section_pct"] > 0.0]
    both = [r for r in smoother if r["random_mean_pct"] > 0.0]
    best = max(rows, key=lambda r: r["three_section_pct"])
    verdict = (
        f"DOp-CBF is smoother than DO-CBF on the three-section road in {len(smoother)} of {len(rows)} settings, "
        f"and on average over the random roads as well in {len(both)}; the paper reports "
        f"{PAPER_THREE_SECTION_PCT:+.2f} % and {PAPER_RANDOM_PCT:+.2f} %. The largest three-section gain here is "
        f"{best['three_section_pct']:+.1f} % ({best['leader']}, sigma {best['sigma']:g}, gains {best['gains']}, "
        f"p {best['clf_p']:g}). Positive: DOp-CBF's RMS of du/dt is lower."
    )
    return "\n".join([markdown_table(head, body, right=False), "", verdict])
