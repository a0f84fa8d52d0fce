"""The RL benchmark: batched evaluation equals the scalar path, statistics, claims, the command, shipped runs."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from dopcbf_gym import metrics, stats
from dopcbf_gym.agents import rl
from dopcbf_gym.agents.idm import IDMPolicy
from dopcbf_gym.agents.nominal import BatchedNominalPolicy, NominalController
from dopcbf_gym.agents.runs import SHIPPED_FILES
from dopcbf_gym.commands import benchmark as bm_cmd
from dopcbf_gym.evaluation import FullThrottle, evaluate_batched, evaluate_quadrotor
from dopcbf_gym.rl_benchmark import BenchmarkConfig, report, run_benchmark
from dopcbf_gym.rl_benchmark.acc import FILTER_GAINS, LEADERS
from dopcbf_gym.rl_benchmark.spec import TRAIN_SEEDS, VARIANTS
from dopcbf_gym.rl_benchmark.task import get_task

ACC, QUAD = get_task("acc"), get_task("quadrotor")
ROW_BY_KEY = ACC.row_by_key
ROWS = ACC.rows

SEEDS = [rl.EVAL_SEED_BASE + i for i in range(3)]
KEYS = (
    "return",
    "min_h_true",
    "rms_jerk",
    "mean_gap",
    "headway_median_s",
    "min_ttc_s",
    "intervention_rate",
    "steps",
    "collision",
    "violation_steps",
    "speed_ratio_to_leader",
    "infeasible_steps",
)


def _compare(batched, scalar):
    assert len(batched) == len(scalar)
    for b, s in zip(batched, scalar, strict=True):
        for k in KEYS:
            if isinstance(s[k], float) and not math.isfinite(s[k]):
                assert b[k] == s[k] or (math.isnan(b[k]) and math.isnan(s[k])), k
            else:
                assert b[k] == pytest.approx(s[k], rel=1e-9, abs=1e-9), k


@pytest.mark.parametrize("layer", ["none", "dopcbf"])
@pytest.mark.parametrize("leader", list(LEADERS))
def test_batched_evaluation_equals_the_scalar_rollouts(layer, leader):
    """IDM and full throttle, batched engine vs scalar env + SafetyFilter, episode by episode."""
    for policy in (IDMPolicy(), FullThrottle()):
        batched = evaluate_batched(policy, SEEDS, layer, env_kwargs={"leader": leader}, gains=FILTER_GAINS)
        scalar = rl.evaluate(policy, lambda: rl.make_env(layer, gains=FILTER_GAINS, leader=leader), SEEDS)
        _compare(batched, scalar.summaries)
        assert {b["leader"] for b in batched} <= {"constant", "braking", "trace"}


@pytest.mark.parametrize("layer", ["none", "dopcbf"])
def test_batched_nominal_equals_the_scalar_nominal_behind_the_filter(layer):
    batched = evaluate_batched(
        BatchedNominalPolicy(), SEEDS, layer, env_kwargs={"leader": "braking"}, gains=FILTER_GAINS
    )
    env = rl.make_env(layer, gains=FILTER_GAINS, leader="braking")
    sf = env.env.env  # Monitor -> TimeLimit -> SafetyFilter
    nominal = NominalController.behind(sf)
    scalar = rl.evaluate(nominal, lambda: env, SEEDS)
    _compare(batched, scalar.summaries)


def test_batched_sb3_policy_equals_its_scalar_evaluation(tmp_path):
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", rl.make_env("none"), policy_kwargs={"net_arch": [8, 8]}, seed=3, device="cpu")
    pol = rl.SB3Policy(model, rl.ObsNormalizer([50.0, 20.0, 0.0, 3.0, 0.0], [400.0, 25.0, 4.0, 4.0, 0.01]))
    obs = np.array([[70.0, 20.0, 0.0, 3.5, 0.0], [30.0, 25.0, -3.0, 1.2, 0.1]], np.float32)
    np.testing.assert_array_equal(pol(obs), np.vstack([pol(o) for o in obs]))
    batched = evaluate_batched(pol, SEEDS, "dopcbf", env_kwargs={"leader": "constant"}, gains=FILTER_GAINS)
    scalar = rl.evaluate(pol, lambda: rl.make_env("dopcbf", gains=FILTER_GAINS, leader="constant"), SEEDS)
    _compare(batched, scalar.summaries)


def test_evaluate_batched_validates_its_input():
    with pytest.raises(ValueError, match="seeds"):
        evaluate_batched(FullThrottle(), [], "none")
    with pytest.raises(ValueError, match="layer"):
        evaluate_batched(FullThrottle(), [1], "dopcfb")
    with pytest.raises(TypeError, match="callable"):
        evaluate_batched(object(), [1], "none")


def _scalar_quadrotor(policy, seeds, layer, wind):
    """The reference: the registered env (behind the scalar SafetyFilter), one episode per seed."""
    import gymnasium as gym

    from dopcbf_gym.wrappers import SafetyFilter

    out = []
    for seed in seeds:
        env = gym.make("dopcbf_gym/QuadrotorWind-v0", wind=wind)
        if layer != "none":
            env = SafetyFilter(env, layer=layer)
        obs, _ = env.reset(seed=seed)
        rec = {
            "steps": 0,
            "return": 0.0,
            "violation_steps": 0,
            "min_h_true": math.inf,
            "jerk2": 0.0,
            "interventions": 0,
            "collision": False,
            "goals": 0,
            "time_to_goal_s": math.nan,
        }
        for k in range(600):
            obs, r, term, trunc, info = env.step(policy(obs))
            rec["steps"] += 1
            rec["return"] += r
            rec["violation_steps"] += info["h_true"] < 0.0
            rec["min_h_true"] = min(rec["min_h_true"], info["h_true"])
            rec["jerk2"] += info["jerk"] ** 2
            rec["interventions"] += bool(layer != "none" and info["safety_filter"]["intervened"])
            if info["goals"] > rec["goals"] and math.isnan(rec["time_to_goal_s"]):
                rec["time_to_goal_s"] = (k + 1) * 0.05
            rec["goals"] = info["goals"]
            if term or trunc:
                rec["collision"] = bool(term)
                break
        rec["rms_jerk"] = math.sqrt(rec.pop("jerk2") / rec["steps"])
        out.append(rec)
    return out


@pytest.mark.parametrize("layer", ["none", "dopcbf"])
def test_batched_quadrotor_evaluation_equals_the_scalar_env(layer):
    from dopcbf_gym.agents.goal_pd import GoalPD
    from dopcbf_gym.rl_benchmark.quadrotor import FullSpeedToGoal

    seen = {"collision": 0, "goals": 0, "interventions": 0}
    for policy in (GoalPD(), FullSpeedToGoal()):
        batched = evaluate_quadrotor(policy, SEEDS, layer, env_kwargs={"wind": "gusts"})
        scalar = _scalar_quadrotor(policy, SEEDS, layer, "gusts")
        for b, s in zip(batched, scalar, strict=True):
            for k, v in s.items():
                if isinstance(v, float) and math.isnan(v):
                    assert math.isnan(b[k]), k
                else:
                    assert b[k] == pytest.approx(v, rel=1e-9, abs=1e-9), k
            seen["collision"] += b["collision"]
            seen["goals"] += b["goals"]
            seen["interventions"] += b["interventions"]
    if layer == "none":  # both fly into the obstacle or a wall
        assert seen["collision"] > 0
    else:  # the filter steers them around it to the goal
        assert seen["collision"] == 0 and seen["goals"] > 0 and seen["interventions"] > 0


# --- statistics and claims ----------------------------------------------------------------
def _fake(row, seed, scenario, **kw):
    base = {
        "steps": 1000,
        "return": 1000.0,
        "violation_steps": 0,
        "any_violation": False,
        "collision": False,
        "speed_error": 5.0,
        "mean_gap": 80.0,
        "min_h_true": 1.0,
        "rms_jerk": 0.3,
        "interventions": 0,
        "infeasible_steps": 0,
        "headway_median_s": 4.0,
        "headway_under_1s_share": 0.0,
        "headway_steps": 1000,
        "min_ttc_s": 20.0,
        "speed_ratio_to_leader": 1.0,
    }
    base.update(kw)
    return dict(base, row=row, seed=seed, scenario=scenario)


def test_row_statistics_are_the_iqm_of_the_seed_by_leader_matrix():
    rng = np.random.default_rng(0)
    ret = rng.uniform(500, 1500, size=(5, 3))
    summ = [
        _fake("ppo_none", sd, ld, **{"return": float(ret[sd, j])}) for sd in range(5) for j, ld in enumerate(LEADERS)
    ]
    summ += [_fake("ppo_none", 0, "three_section", **{"return": -1.0})]  # not a held-out scenario
    st = report.row_statistics(ACC, summ, [ROW_BY_KEY["ppo_none"]], reps=500)
    point, lo, hi = st["ppo_none"]["iqm"]["mean_return"]
    assert point == pytest.approx(stats.iqm(ret)) and lo < point < hi
    ref = stats.stratified_bootstrap_ci({"x": ret}, stats.iqm, reps=500, seed=0)["x"]
    assert (lo, hi) == pytest.approx((ref.lo, ref.hi))
    assert st["ppo_none"]["extra"]["three_section"]["mean_return"] == -1.0
    line = report.markdown_table(st, ROWS, ACC.efficiency_columns).splitlines()[2]
    assert line.startswith("| PPO, no filter | ") and f"{point:.0f} [{lo:.0f}, {hi:.0f}]" in line


def _stats_for(collide_pct, interv, speed, lag_share, un_share=0.2, sh_share=0.0, roads=200):
    summ = []
    for ld in LEADERS:
        for sd in range(5):
            for ep in range(20):
                summ.append(
                    _fake("ppo_none", sd, ld, collision=ep < collide_pct / 5, violation_steps=int(un_share * 1000))
                )
                summ.append(
                    _fake(
                        "ppo_dopcbf_pen",
                        sd,
                        ld,
                        interventions=int(interv * 1000),
                        speed_ratio_to_leader=speed,
                        violation_steps=int(sh_share * 1000),
                    )
                )
                summ.append(_fake("ppo_lag", sd, ld, violation_steps=int(lag_share * 1000)))
                summ.append(_fake("nominal+dopcbf", 0, ld, mean_gap=75.0))
    rows = [ROW_BY_KEY[k] for k in ("ppo_none", "ppo_dopcbf_pen", "ppo_lag", "nominal+dopcbf")]
    return report.claims(ACC, report.row_statistics(ACC, summ, rows, reps=200), roads)


def _verdicts(checks):
    return {c["claim"]: c["holds"] for c in checks}


def test_claims_hold_fail_and_are_not_checked_with_too_few_roads():
    good = _verdicts(_stats_for(collide_pct=0.0, interv=0.1, speed=0.95, lag_share=0.05))
    assert len(good) == 6 and all(good.values())
    checks = _stats_for(collide_pct=10.0, interv=0.5, speed=0.6, lag_share=0.5)
    bad = _verdicts(checks)
    failing = {k for k, v in bad.items() if not v}
    assert len(failing) == 4
    for part in (
        "intervention rate under 0.3",
        "collides in under 5 %",
        "0.8 of the leader's mean speed",
        "PPO-Lagrangian, no filter: deployed violation time share",
    ):
        assert any(part in k for k in failing), part
    assert any("no violation in any held-out episode" in k and v for k, v in bad.items())
    assert "limit" in next(c["why"] for c in checks if c["claim"].startswith("PPO-Lagrangian"))
    few = _stats_for(collide_pct=10.0, interv=0.5, speed=0.6, lag_share=0.5, roads=3)
    assert all(c["holds"] is None for c in few)
    assert "not checked" in report.claims_markdown(few, 3) and "does not hold" not in report.claims_markdown(few, 3)


def test_the_quadrotor_claims_see_a_hovering_agent():
    """An unshielded agent that never reaches a goal fails "PPO learns to reach goals"; one that does passes."""

    def summ(row, goals, ret):
        return {
            "steps": 600,
            "return": ret,
            "violation_steps": 0,
            "any_violation": False,
            "collision": False,
            "min_h_true": 1.0,
            "rms_jerk": 1.0,
            "interventions": 0,
            "infeasible_steps": 0,
            "goals": goals,
            "time_to_goal_s": 8.0 if goals else math.nan,
            "row": row,
        }

    for goals, holds in ((0, False), (2, True)):
        data = [
            dict(summ("ppo_none", goals, 100.0 + goals), seed=sd, scenario=w)
            for sd in range(5)
            for w in QUAD.scenarios
            for _ in range(60)
        ]
        data += [dict(summ("goal_pd+dopcbf", 3, 300.0), seed=0, scenario=w) for w in QUAD.scenarios for _ in range(60)]
        st = report.row_statistics(QUAD, data, [QUAD.row_by_key["ppo_none"], QUAD.row_by_key["goal_pd+dopcbf"]], 200)
        v = _verdicts(QUAD.claims(st, 60))
        assert next(val for k, val in v.items() if "learns to reach goals" in k) is holds
        assert all(val for k, val in v.items() if "is not the" in k)


# --- the command, the shipped runs -----------------------------------------------------------
def test_benchmark_small_run_on_the_shipped_policies(tmp_path):
    from dopcbf_gym.rl_benchmark import docs_markers

    out = tmp_path / "bench"
    docs = tmp_path / "doc.md"
    sections = ["acc", "quadrotor", "summary"]
    docs.write_text(
        "intro\n" + "".join(f"{a}\nSTALE-{n}\n{b}\n" for n in sections for a, b in [docs_markers(n)]) + "outro\n"
    )
    p = argparse.ArgumentParser()
    bm_cmd.configure(p)
    rows = ["ppo_none", "ppo_pidlag", "idm+dopcbf", "goal_pd+dopcbf", "nominal+dopcbf"]
    args = p.parse_args(
        [
            "--roads",
            "2",
            "--seeds",
            "0",
            "1",
            "--rows",
            *rows,
            "--workers",
            "1",
            "--no-progress",
            "--no-comfort",
            "--out",
            str(out),
            "--docs",
            str(docs),
        ]
    )
    assert bm_cmd.run(args) == 0
    res = json.loads((out / "acc" / "results.json").read_text())
    assert set(res["rows"]) == {"ppo_none", "ppo_pidlag", "idm+dopcbf", "nominal+dopcbf"}
    assert res["rows"]["ppo_none"]["seeds"] == [0, 1]
    assert res["rows"]["idm+dopcbf"]["seeds"] == [0]  # classical rows run once
    quad = json.loads((out / "quadrotor" / "results.json").read_text())
    assert set(quad["rows"]) == {"ppo_none", "ppo_pidlag", "goal_pd+dopcbf"}
    # the stored per-leader aggregate equals a direct evaluation
    direct = evaluate_batched(
        IDMPolicy(), rl.heldout_roads(2), "dopcbf", env_kwargs={"leader": "hwfet"}, gains=FILTER_GAINS
    )
    stored = res["rows"]["idm+dopcbf"]["per_scenario"]["hwfet"]
    for col, val in metrics.aggregate(direct).items():
        assert stored[col] == pytest.approx(val, nan_ok=True), col
    assert all(c["holds"] is None for c in res["claims"])  # 2 roads: nothing is checked
    table = (out / "acc" / "table.md").read_text()
    assert "not checked" in table and "IDM + DOp-CBF" in table and "PID-Lagrangian" in table
    text = docs.read_text()
    assert text.startswith("intro\n") and text.endswith("outro\n") and "STALE-" not in text
    assert "GoalPD" in text or "goal" in text.lower()
    for task in ("acc", "quadrotor"):
        for f in ("bars.png", "learning_curves.png"):
            _assert_png(out / task / f)
    assert (out / "summary.md").exists()


def _assert_png(path, min_px=(400, 300)):
    from tests.figures import assert_figure

    assert_figure(path, min_px)


def test_benchmark_rejects_bad_config_and_missing_policies(tmp_path):
    with pytest.raises(ValueError, match="rows"):
        BenchmarkConfig(rows=("ppo_magic",))
    with pytest.raises(ValueError, match="roads"):
        BenchmarkConfig(roads=0)
    with pytest.raises(FileNotFoundError, match="ppo_none_s0"):
        run_benchmark(
            BenchmarkConfig(rows=("ppo_none",), policies=str(tmp_path), out=str(tmp_path / "o")), progress=False
        )


@pytest.mark.parametrize("task", [ACC, QUAD], ids=lambda t: t.name)
def test_shipped_policies_are_small_complete_and_record_their_settings(task):
    import yaml

    from dopcbf_gym.agents.policies import ActorPolicy

    root = rl.shipped_policies_dir()
    total = sum(f.stat().st_size for f in root.rglob("*") if f.is_file())
    assert total <= 5_000_000, f"shipped policies take {total} bytes"
    d = root / task.name
    hp = rl.load_hyperparams(task.env_id)
    assert set(task.train_seeds) <= set(TRAIN_SEEDS) and task.train_seeds
    for v in VARIANTS:
        for sd in task.train_seeds:
            run = d / v.run_name(sd)
            for f in SHIPPED_FILES:
                assert (run / f).exists(), (run, f)
            assert not (run / "model.zip").exists()  # shipped runs hold no pickle
            cfg = rl.TrainConfig.from_dict(yaml.safe_load((run / "config.yaml").read_text())).to_dict()
            assert cfg["env_id"] == task.env_id and cfg["seed"] == sd
            assert cfg["layer"] == v.layer == rl.run_layer(run)
            assert cfg["intervention_penalty"] == v.intervention_penalty and cfg["algo"] == v.algo
            assert cfg["cost_limit"] == (task.cost_limit if v.constrained else None)
            budget = task.lagrangian_timesteps if v.constrained and task.lagrangian_timesteps else hp["n_timesteps"]
            assert cfg["timesteps"] == budget and cfg["n_envs"] == hp["n_envs"]
            special = ("n_timesteps", "n_envs", "engine", "checkpoint_freq", "env_kwargs")
            assert cfg["hyperparams"] == {k: val for k, val in hp.items() if k not in special}, run
            gains = task.filter_gains()
            if v.layer != "none" and gains is not None:
                assert cfg["gains"]["kappa_max"] == gains["kappa_max"]
            log = rl.read_training_log(run / "training_log.csv")
            assert log["timesteps"][-1] >= budget
            pol = rl.load_policy(run)
            assert isinstance(pol, ActorPolicy)
    import gymnasium as gym

    env = gym.make(task.env_id)
    obs, _ = env.reset(seed=0)
    pol = rl.load_policy(d / VARIANTS[0].run_name(task.train_seeds[0]))
    assert pol(obs[None]).shape == (1, *env.action_space.shape)


def test_ppo_lagrangian_trains_through_the_rl_api_and_loads(tmp_path):
    res = rl.train(
        layer="none",
        algo="ppo_lag",
        cost_limit=5.0,
        seed=0,
        timesteps=1024,
        n_envs=4,
        run_dir=tmp_path / "lag",
        progress_bar=False,
        tensorboard=False,
        overrides={"n_steps": 256, "batch_size": 128, "n_epochs": 1},
    )
    from dopcbf_gym.agents.ppo_lag import PPOLag

    assert isinstance(res.model, PPOLag) and res.model.cost_limit == 5.0
    assert rl.run_algo(tmp_path / "lag") == "ppo_lag"
    assert isinstance(rl.load_policy(tmp_path / "lag", fast=False).model, PPOLag)
    actor = rl.load_policy(tmp_path / "lag")  # the run's actor.npz: the same actions, no pickle
    obs = np.array([[80.0, 20.0, 0.0, 4.0, 0.0]], np.float32)
    np.testing.assert_allclose(actor(obs), rl.load_policy(tmp_path / "lag", fast=False)(obs[0])[None], atol=1e-5)
    with pytest.raises(ValueError, match="cost_limit"):
        rl.TrainConfig(algo="ppo_lag", cost_limit=-1.0)
    with pytest.raises(ValueError, match="cost_limit"):
        rl.TrainConfig(algo="ppo_lag")
    with pytest.raises(ValueError, match="only for algo"):
        rl.TrainConfig(algo="ppo", cost_limit=3.0)


@pytest.mark.slow
def test_benchmark_retrain_trains_then_evaluates_and_resumes(tmp_path):
    cfg = BenchmarkConfig(
        retrain=True,
        timesteps=2048,
        seeds=(0,),
        roads=3,
        workers=2,
        plots=False,
        rows=("ppo_none", "ppo_dopcbf_pen", "ppo_lag"),
        out=str(tmp_path),
    )
    run_benchmark(cfg, progress=False)
    for name in ("ppo_none_s0", "ppo_dopcbf_pen_s0", "ppo_lag_s0"):
        assert rl.run_complete(tmp_path / "runs" / name, 2048)
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["rows"]["ppo_dopcbf_pen"]["pooled"]["collisions"] == 0
    before = (tmp_path / "runs" / "ppo_none_s0" / "model.zip").stat().st_mtime_ns
    run_benchmark(cfg, progress=False)  # finished runs are not trained again
    assert (tmp_path / "runs" / "ppo_none_s0" / "model.zip").stat().st_mtime_ns == before
