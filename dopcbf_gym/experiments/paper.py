"""The paper's reported numbers and the generated paper-vs-measured Markdown table.

The paper's values are transcribed once here (from its simulation section); the measured
column is filled from a results dict produced by ``dopcbf reproduce``. Nothing measured is
typed by hand.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from dopcbf_gym.io import markdown_table

#: the paper's claims (its simulation section, as summarised in ``docs/model.md``)
PAPER = {
    "cbf_first_violation_s": 26.0,  # "System safety starts to fail around t = 26 s"
    "docbf_gap_m": 70.0,  # "keeping the following distance ... around 70 m"
    "rms_docbf": 0.0038,  # RMS of du/dt after DO convergence (units not given)
    "rms_dopcbf": 0.0034,
    "rms_improvement_pct": 11.96,
    "roads": 1000,
    "roads_safe_fraction": 1.0,  # "In all cases, safety was successfully maintained"
    "roads_improvement_mean_pct": 22.73,
    "roads_improvement_max_pct": 42.18,
    "roads_improvement_min_pct": 3.60,
}


def _f(x: Any, fmt: str = "{:.4g}", unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    if isinstance(x, bool):
        return "yes" if x else "no"
    return fmt.format(x) + (f" {unit}" if unit else "")


def table_rows(res: Mapping[str, Any]) -> list[dict[str, str]]:
    """Rows ``{quantity, paper, measured, note}`` from the reproduce results dict."""
    runs = res["three_section"]
    cbf, do, dop = runs["cbf"], runs["docbf"], runs["dopcbf"]
    rows = [
        {
            "quantity": "Regular CBF, three-section road: first time h_true < 0",
            "paper": "about 26 s",
            "measured": _f(cbf["first_violation_s"], "{:.2f}", "s"),
            "note": f"min h_true {_f(cbf['min_h_true'], '{:.2f}', 'm')}",
        },
        {
            "quantity": "DO-CBF, three-section road: h_true >= 0 throughout",
            "paper": "yes",
            "measured": _f(not do["any_violation"]),
            "note": f"min h_true {_f(do['min_h_true'], '{:.2f}', 'm')}",
        },
        {
            "quantity": "DOp-CBF, three-section road: h_true >= 0 throughout",
            "paper": "yes",
            "measured": _f(not dop["any_violation"]),
            "note": f"min h_true {_f(dop['min_h_true'], '{:.2f}', 'm')}",
        },
        {
            "quantity": "DO-CBF following distance",
            "paper": "about 70 m",
            "measured": _f(do["mean_gap"], "{:.1f}", "m"),
            "note": "mean gap over the run (flat / decline / incline: "
            + " / ".join(_f(do.get(f"mean_gap_{s}"), "{:.1f}") for s in ("flat", "decline", "incline"))
            + " m)",
        },
        {
            "quantity": "DOp-CBF mean gap on the flat section (paper: closer than DO-CBF)",
            "paper": "closer",
            "measured": _f(dop.get("mean_gap_flat"), "{:.1f}", "m")
            + f" vs {_f(do.get('mean_gap_flat'), '{:.1f}', 'm')}",
            "note": "decline / incline: "
            + " / ".join(_f(dop.get(f"mean_gap_{s}"), "{:.1f}") for s in ("decline", "incline"))
            + " m",
        },
        {
            "quantity": "RMS du/dt after warm-up, DO-CBF (three-section)",
            "paper": _f(PAPER["rms_docbf"]) + " (no unit)",
            "measured": _f(do["rms_jerk"], "{:.4f}", "m/s^3") + f" = {_f(do['rms_jerk_g'], '{:.4f}')} g/s",
            "note": f"warm-up {res['parameters']['warmup_s']} s",
        },
        {
            "quantity": "RMS du/dt after warm-up, DOp-CBF (three-section)",
            "paper": _f(PAPER["rms_dopcbf"]) + " (no unit)",
            "measured": _f(dop["rms_jerk"], "{:.4f}", "m/s^3") + f" = {_f(dop['rms_jerk_g'], '{:.4f}')} g/s",
            "note": "",
        },
        {
            "quantity": "RMS du/dt improvement of DOp-CBF over DO-CBF (three-section)",
            "paper": _f(PAPER["rms_improvement_pct"], "{:.2f}", "%"),
            "measured": _f(res["three_section_rms_improvement_pct"], "{:.2f}", "%"),
            "note": "positive = DOp-CBF smoother",
        },
        {
            "quantity": "RMS u (the figure caption's wording) improvement, three-section",
            "paper": "not given",
            "measured": _f(res.get("three_section_rms_u_improvement_pct"), "{:.2f}", "%"),
            "note": f"RMS u after warm-up: DO-CBF {_f(do.get('rms_u'), '{:.3f}', 'm/s^2')}, "
            f"DOp-CBF {_f(dop.get('rms_u'), '{:.3f}', 'm/s^2')}",
        },
    ]
    for c in res.get("dt_check", []):
        rows.append(
            {
                "quantity": f"Discretisation check: three-section RMS du/dt improvement at dt = {c['dt_s']:g} s",
                "paper": "(ode45)",
                "measured": _f(c["rms_improvement_pct"], "{:.2f}", "%"),
                "note": f"DO-CBF {_f(c['rms_jerk_docbf'], '{:.4f}')}, DOp-CBF {_f(c['rms_jerk_dopcbf'], '{:.4f}')} m/s^3",
            }
        )
    st = res.get("random_roads")
    if st:
        n = st["roads"]
        for layer, name in (("docbf", "DO-CBF"), ("dopcbf", "DOp-CBF")):
            a = st["layers"].get(layer)
            if a is None:
                continue
            rows.append(
                {
                    "quantity": f"Random roads: share of runs with h_true >= 0 throughout, {name}",
                    "paper": f"all ({PAPER['roads']} roads)",
                    "measured": f"{a['safe']}/{n} = {_f(100 * a['safe_fraction'], '{:.1f}')} %",
                    "note": f"collisions {a['collisions']}, worst min h_true {_f(a['min_h_true'], '{:.2f}', 'm')}, "
                    f"top speed {_f(a.get('max_speed', {}).get('max'), '{:.2f}', 'm/s')}",
                }
            )
        imp = st["rms_improvement_pct"]
        for key, label in (("mean", "mean"), ("max", "max"), ("min", "min")):
            rows.append(
                {
                    "quantity": f"Random roads: RMS du/dt improvement, {label}",
                    "paper": _f(PAPER[f"roads_improvement_{key}_pct"], "{:.2f}", "%"),
                    "measured": _f(imp[key], "{:.2f}", "%"),
                    "note": f"median {_f(imp['median'], '{:.2f}', '%')}; DOp-CBF smoother on "
                    f"{st['dopcbf_smoother_roads']}/{n} roads"
                    if key == "mean"
                    else "",
                }
            )
    if st and st.get("rms_u_improvement_pct"):
        iu = st["rms_u_improvement_pct"]
        rows.append(
            {
                "quantity": "Random roads: RMS u (caption's wording) improvement, mean [min, max]",
                "paper": "not given",
                "measured": f"{_f(iu['mean'], '{:.2f}', '%')} [{_f(iu['min'], '{:.2f}')}, {_f(iu['max'], '{:.2f}')}] %",
                "note": "secondary reading of the paper's metric, reported for completeness",
            }
        )
    for s in res.get("sigma_study", []):
        rows.append(
            {
                "quantity": f"DOp-CBF, sigma = {s['sigma']:g}: min h_true / mean gap / RMS du/dt",
                "paper": "small sigma: risk; large: conservative",
                "measured": f"{_f(s['min_h_true'], '{:.2f}', 'm')} / {_f(s['mean_gap'], '{:.1f}', 'm')} / "
                f"{_f(s['rms_jerk'], '{:.4f}', 'm/s^3')}",
                "note": f"first violation {_f(s['first_violation_s'], '{:.2f}', 's')}",
            }
        )
    return rows


def markdown(res: Mapping[str, Any]) -> str:
    """The generated Markdown: paper vs measured, then the parameters used."""
    lines = [
        "<!-- generated by `dopcbf reproduce`; do not edit by hand -->",
        f"### Paper vs measured (preset `{res['parameters']['preset']}`)",
        "",
        markdown_table(
            ["quantity", "paper", "measured", "note"],
            [[r["quantity"], r["paper"], r["measured"], r["note"]] for r in table_rows(res)],
            right=False,
        ),
        "",
        "### Parameters used",
        "",
        markdown_table(
            ["parameter", "value"],
            [[f"`{k}`", _f(v) if isinstance(v, float) else v] for k, v in res["parameters"].items()],
            right=False,
        ),
    ]
    if res.get("cross_check"):
        cc = res["cross_check"]
        lines += [
            "",
            f"Batched closed-form study vs scalar OSQP path on {cc['roads']} road(s) x {len(cc['layers'])} "
            f"layer(s): max |du| = {cc['max_abs_du']:.2e} m/s^2, max |d rms_jerk| = {cc['max_abs_drms']:.2e} m/s^3.",
        ]
    if res.get("timing"):
        t = res["timing"]
        lines += ["", "Wall time [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in t.items()) + "."]
    return "\n".join(lines) + "\n"


__all__ = ["PAPER", "markdown", "table_rows"]
