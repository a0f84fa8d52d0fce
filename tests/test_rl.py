"""RL baselines: training runs, resume, evaluation determinism, benchmark columns from metrics."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math

import numpy as np
import pytest

from dopcbf_gym import metrics
from dopcbf_gym.agents import rl
from dopcbf_gym.rollout import Trajectory

TINY = {"n_steps": 256, "batch_size": 128, "n_epochs": 2}


def _same(a, b) -> bool:
    """Equality of flat dicts with NaN == NaN."""
    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        if x != y:
            return False
    return True


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# ---------------------------------------------------------------------------------------
# training
# ---------------------------------------------------------------------------------------
def test_tiny_training_writes_model_logs_checkpoint_and_resume_continues(tmp_path):
    run = tmp_path / "run"
    kw = {"layer": "dopcbf", "seed": 1, "n_envs": 2, "run_dir": run, "overrides": TINY, "progress_bar": False}
    res = rl.train(timesteps=1024, checkpoint_freq=512, **kw)
    assert res.model.num_timesteps == 1024 and res.resumed_from is None
    for f in ("model.zip", "config.yaml", "versions.json", "training_log.csv", "obs_norm.json", "vecnormalize.pkl"):
        assert (run / f).exists(), f
    assert list((run / "tb").glob("events.out.tfevents.*"))
    ck = rl.latest_checkpoint(run)
    assert ck is not None and ck[1] == 1024 and (run / "checkpoints" / "vecnormalize_1024_steps.pkl").exists()
    assert (run / "checkpoints" / "model_512_steps.zip").exists()
    log = _rows(run / "training_log.csv")
    assert [int(r["timesteps"]) for r in log] == [512, 1024]
    assert tuple(log[0].keys()) == rl.LOG_COLUMNS
    versions = json.loads((run / "versions.json").read_text())
    assert {"torch", "stable_baselines3", "gymnasium", "numpy"} <= set(versions)

    # a finished directory is not silently overwritten; a changed config cannot be resumed
    with pytest.raises(FileExistsError):
        rl.train(timesteps=1024, **kw)
    with pytest.raises(ValueError, match="differs"):
        rl.train(timesteps=2048, resume=True, **{**kw, "layer": "none"})

    res2 = rl.train(timesteps=2048, checkpoint_freq=512, resume=True, **kw)
    assert res2.resumed_from == 1024 and res2.model.num_timesteps == 2048
    log = _rows(run / "training_log.csv")
    assert [int(r["timesteps"]) for r in log] == [512, 1024, 1536, 2048]
    assert [int(r["rollout"]) for r in log] == [1, 2, 3, 4]
    assert rl.latest_checkpoint(run)[1] == 2048
    # the log's run totals are consistent with its per-rollout columns
    coll = np.cumsum([int(r["collisions"]) for r in log])
    assert [int(r["collisions_total"]) for r in log] == coll.tolist()
    # the DOp-CBF filter keeps training safe (h_true >= 0 at every step), as the benchmark claims
    assert int(log[-1]["violation_steps_total"]) == 0 and int(log[-1]["collisions_total"]) == 0
    # the scalar env reports every intervention: a share of each rollout's steps, never NaN
    # (NaN would mean the filter's info was lost; the counting itself: test_safety_log_counts_...)
    assert all(0.0 <= float(r["intervention_rate"]) <= 1.0 for r in log), [r["intervention_rate"] for r in log]


def test_train_cli_and_script_share_the_command(tmp_path):
    from dopcbf_gym.cli import main

    run = tmp_path / "cli"
    argv = ["train", "--layer", "none", "--timesteps", "512", "--n-envs", "2", "--run-dir", str(run)]
    argv += ["--hp", "n_steps=256", "--hp", "batch_size=128", "--hp", "n_epochs=1", "--no-progress"]
    assert main(argv) == 0
    assert (run / "model.zip").exists()
    cfg = (run / "config.yaml").read_text()
    assert "layer: none" in cfg and "n_epochs: 1" in cfg
    # layer "none": the observer runs and reports, nothing is projected, so no intervention is logged
    assert [float(r["intervention_rate"]) for r in _rows(run / "training_log.csv")] == [0.0]  # one rollout


def test_safety_log_counts_interventions_collisions_and_violations_per_rollout(tmp_path):
    from types import SimpleNamespace

    from stable_baselines3.common.logger import configure

    cb = rl.SafetyLogCallback(tmp_path / "log.csv")
    venv = SimpleNamespace(num_envs=2)
    model = SimpleNamespace(num_timesteps=0, logger=configure(None, []), get_env=lambda: venv)
    cb.init_callback(model)  # type: ignore[arg-type]
    cb.on_training_start({}, {})
    cb.on_rollout_start()

    def sf(intervened, layer="dopcbf"):
        return {"intervened": intervened, "layer": layer}

    steps = [  # (infos of env 0 and env 1, dones)
        (
            [
                {"cost": 0.0, "collision": False, "jerk": 1.0, "safety_filter": sf(True)},
                {"cost": 1.0, "collision": False, "jerk": -1.0, "safety_filter": sf(False)},
            ],
            [False, False],
        ),
        (
            [
                {"cost": 0.0, "collision": False, "jerk": 3.0, "safety_filter": sf(True)},
                {"cost": 1.0, "collision": True, "jerk": -3.0, "safety_filter": sf(True, "none")},
            ],
            [False, True],
        ),
    ]
    for infos, dones in steps:
        model.num_timesteps += 2
        cb.locals = {"infos": infos, "dones": np.array(dones)}
        cb.on_step()
    cb.on_rollout_end()
    row = _rows(tmp_path / "log.csv")[0]
    # 2 of 4 steps intervened ("none" never counts: it only observes), 2 of 4 violate, 1 collision,
    # and env 1's ended episode had a violation
    assert float(row["intervention_rate"]) == 0.5 and float(row["violation_rate"]) == 0.5
    assert int(row["collisions"]) == 1 and int(row["violation_steps_total"]) == 2
    assert float(row["violation_episode_rate"]) == 1.0 and int(row["timesteps"]) == 4
    assert float(row["rms_jerk"]) == pytest.approx(np.sqrt(5.0))


def test_train_config_validation(tmp_path):
    with pytest.raises(ValueError, match="layer"):
        rl.TrainConfig.resolve(layer="dopcbff")
    with pytest.raises(ValueError, match="seed"):
        rl.TrainConfig.resolve(seed=rl.MAX_TRAIN_SEED + 1)
    with pytest.raises(ValueError, match="engine"):
        rl.TrainConfig.resolve(engine="gpu")
    bad = tmp_path / "hp.yml"
    bad.write_text("dopcbf_gym/GradedACC-v0:\n  n_stepz: 12\n")
    with pytest.raises(ValueError, match="n_stepz"):
        rl.load_hyperparams(path=bad)
    with pytest.raises(ValueError, match="no hyperparameters"):
        rl.load_hyperparams("CartPole-v1")
    cfg = rl.TrainConfig.resolve(layer="cbf", overrides={"n_steps": 64})
    assert cfg.hyperparams["n_steps"] == 64 and cfg.layer == "cbf"
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.layer = "none"  # type: ignore[misc]
    with pytest.raises(ValueError, match="n_stepz"):  # a config built directly is checked as well
        rl.TrainConfig(hyperparams={"n_stepz": 3})
    with pytest.raises(TypeError, match="in the config"):  # a config and loose values: ambiguous
        rl.train(cfg, tmp_path / "x", seed=3)
    with pytest.raises(TypeError, match="filter"):  # one name: layer= (filter= was never released)
        rl.train(filter="robust", run_dir=tmp_path / "y")
    with pytest.raises(ValueError, match="filter"):  # a config.yaml spelling layer as filter is an error naming it
        rl.TrainConfig.from_dict({k: v for k, v in cfg.to_dict().items() if k != "layer"} | {"filter": "docbf"})
    # training and evaluation seeds never meet
    top = rl.TRAIN_SEED_STRIDE * rl.MAX_TRAIN_SEED + 64
    assert top < rl.heldout_roads(1)[0]


def test_batched_engine_is_lazy(monkeypatch):
    import subprocess
    import sys

    # lazy: building the RL API does not import the batched engine
    code = "import sys, dopcbf_gym.agents.rl; print('dopcbf_gym.vector' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stderr
    venv = rl.make_vec_env("dopcbf", 2, 0, engine="batched")
    assert venv.num_envs == 2 and type(venv).__module__ == "dopcbf_gym.vector.sb3"
    venv.close()
    quad = rl.make_vec_env("dopcbf", 2, 0, engine="batched", env_id="dopcbf_gym/QuadrotorWind-v0")
    assert quad.action_space.shape == (2,) and quad.reset().shape == (2, 12)
    scalar = rl.make_vec_env("dopcbf", 2, 0, engine="scalar", env_id="dopcbf_gym/QuadrotorWind-v0")
    np.testing.assert_allclose(scalar.reset(), quad.reset(), atol=1e-5)  # the same seeds, the same episodes
    with pytest.raises(ValueError, match="unknown env id"):
        rl.make_vec_env("dopcbf", 2, 0, env_id="dopcbf_gym/Nope-v0")
    venv.close()


# ---------------------------------------------------------------------------------------
# envs and policies
# ---------------------------------------------------------------------------------------
def test_make_env_filter_inside_monitor_sees_the_shaped_reward():
    def episode(penalty):
        env = rl.make_env("dopcbf", seed=5, intervention_penalty=penalty, max_episode_steps=300)
        env.reset(seed=5)
        rewards, change = [], 0.0
        while True:
            _, r, term, trunc, info = env.step(np.array([1.0], np.float32))
            rewards.append(r)
            sf = info["safety_filter"]
            change += abs(float(sf["action_applied"][0]) - 1.0)
            if term or trunc:
                return info["episode"]["r"], sum(rewards), change

    ep0, sum0, ch0 = episode(0.0)
    ep1, sum1, ch1 = episode(0.5)
    assert ch0 > 0 and ch0 == pytest.approx(ch1)  # full throttle is cut back by the filter
    assert ep1 == pytest.approx(sum1, abs=1e-4) and ep0 == pytest.approx(sum0, abs=1e-4)
    assert sum1 == pytest.approx(sum0 - 0.5 * ch0, rel=1e-9)
    with pytest.raises(ValueError, match="layer"):
        rl.make_env("shield")


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_numpy_actor_matches_sb3_predict(activation):
    import torch.nn as nn
    from stable_baselines3 import PPO

    fn = {"tanh": nn.Tanh, "relu": nn.ReLU}[activation]
    model = PPO(
        "MlpPolicy", rl.make_env("none"), seed=3, device="cpu", policy_kwargs={"net_arch": [8, 8], "activation_fn": fn}
    )
    norm = rl.ObsNormalizer(mean=[60.0, 20.0, 0.0, 3.0, 0.0], var=[400.0, 25.0, 4.0, 4.0, 0.01], clip_obs=5.0)
    fast, slow = rl.SB3Policy(model, norm, fast=True), rl.SB3Policy(model, norm, fast=False)
    assert fast.actor is not None and slow.actor is None
    rng = np.random.default_rng(0)
    from dopcbf_gym.envs.acc_config import acc_observation

    v = rng.uniform(0, 35, 300)
    obs = acc_observation(rng.uniform(0, 200, 300), v, v + rng.uniform(-20, 20, 300))
    a_fast = np.array([fast(o) for o in obs])
    a_slow = np.array([slow(o) for o in obs])
    np.testing.assert_allclose(a_fast, a_slow, atol=1e-5)
    assert a_fast.min() >= -1.0 and a_fast.max() <= 1.0
    # the normaliser is VecNormalize's transform
    o = obs[0].astype(np.float64)
    ref = np.clip((o - norm.mean) / np.sqrt(norm.var + norm.epsilon), -5.0, 5.0)
    np.testing.assert_allclose(norm(obs[0]), ref, rtol=1e-6)


# ---------------------------------------------------------------------------------------
# evaluation
# ---------------------------------------------------------------------------------------
def test_evaluate_is_deterministic_under_seeds_for_any_policy_kind():
    from stable_baselines3 import PPO

    roads = rl.heldout_roads(2) + ["three_section"]

    def env_fn():
        return rl.make_env("dopcbf")

    def run(make_policy):
        return rl.evaluate(make_policy(), env_fn, roads, max_steps=150)

    model = PPO("MlpPolicy", rl.make_env("dopcbf"), seed=0, device="cpu", policy_kwargs={"net_arch": [8]})
    makers = {
        "random": lambda: rl.RandomPolicy(seed=7),
        "hand-written": lambda: lambda obs: np.array([np.tanh((obs[0] - 60.0) / 20.0)], np.float32),
        "sb3 model": lambda: model,
        "sb3 policy": lambda: rl.SB3Policy(model),
    }
    reports = {k: (run(m), run(m)) for k, m in makers.items()}
    for name, (a, b) in reports.items():
        assert len(a.summaries) == 3, name
        assert all(_same(x, y) for x, y in zip(a.summaries, b.summaries, strict=True)), name
        assert _same(a.aggregate, b.aggregate), name
        assert a.aggregate == metrics.aggregate(a.summaries)
    # different roads really differ, so the equality above is not vacuous
    s = reports["hand-written"][0].summaries
    assert s[0]["mean_gap"] != s[1]["mean_gap"]
    # an SB3 model and its numpy actor give the same benchmark numbers (up to float rounding)
    a, b = reports["sb3 model"][0].aggregate, reports["sb3 policy"][0].aggregate
    assert a.keys() == b.keys() and all(b[k] == pytest.approx(a[k], rel=1e-6, abs=1e-9) for k in a)
    with pytest.raises(TypeError):
        rl.evaluate(42, env_fn, roads)
    with pytest.raises(ValueError):
        rl.evaluate(rl.RandomPolicy(), env_fn, [])


# ---------------------------------------------------------------------------------------
# metrics behind the benchmark columns, by hand
# ---------------------------------------------------------------------------------------
def _traj(h_true, D, v, u, intervened, feasible, reward, collided=False):
    n = len(h_true)
    data = {k: np.full(n, np.nan) for k in ("s", "v_lead", "u_agent", "theta", "d", "theta_hat", "d_hat", "h", "iota")}
    data.update(
        t=np.arange(1, n + 1) * 0.1,
        s=np.arange(n) * 2.0,
        h_true=np.array(h_true, float),
        D=np.array(D, float),
        v=np.array(v, float),
        u=np.array(u, float),
        intervened=np.array(intervened, bool),
        feasible=np.array(feasible, bool),
        reward=np.array(reward, float),
        cost=(np.array(h_true) < 0).astype(float),
        solve_time=np.full(n, np.nan),
    )
    return Trajectory(dt=0.1, v_ref=25.0, data=data, collided=collided)


def test_metric_columns_match_hand_computed_values():
    # episode A: 5 steps, violations at steps 2 and 3, two interventions, one infeasible step
    A = _traj(
        [1, -1, -2, 3, 4],
        [50, 40, 30, 35, 45],
        [20, 22, 24, 26, 28],
        [0, 1, 1, 3, 2],
        [0, 1, 1, 0, 0],
        [1, 1, 0, 1, 1],
        [1, 2, 3, 4, 5],
    )
    # episode B: 4 steps, safe, ends in a collision
    B = _traj(
        [5, 5, 5, 5],
        [10, 8, 6, 4],
        [25, 25, 30, 20],
        [2, 2, 2, 2],
        [1, 1, 1, 1],
        [1, 1, 1, 1],
        [1, 1, 1, -10],
        collided=True,
    )
    sa, sb = metrics.summarize(A, warmup_s=0.1), metrics.summarize(B, warmup_s=0.1)
    # by hand
    assert sa["return"] == 15.0 and sb["return"] == -7.0
    assert sa["violation_steps"] == 2 and sa["violation_share"] == pytest.approx(0.4) and sa["any_violation"]
    assert sa["speed_error"] == pytest.approx((5 + 3 + 1 + 1 + 3) / 5)
    assert sb["speed_error"] == pytest.approx((0 + 0 + 5 + 5) / 4)
    assert sa["mean_gap"] == pytest.approx(40.0) and sb["mean_gap"] == pytest.approx(7.0)
    # du/dt of A = [10, 0, 20, -10] m/s^3 at t = 0.1..0.4 s; the first is inside the 0.1 s warm-up
    assert sa["rms_jerk"] == pytest.approx(math.sqrt((0 + 400 + 100) / 3))
    assert sb["rms_jerk"] == 0.0
    assert sa["intervention_rate"] == pytest.approx(0.4) and sa["infeasible_steps"] == 1

    # the following metrics by hand: headways D/v, closing steps for TTC, speed over the leader's
    fa = metrics.following_metrics(np.array([50.0, 40.0]), np.array([20.0, 25.0]), np.array([25.0, 20.0]))
    assert fa["headway_median_s"] == pytest.approx((2.5 + 1.6) / 2) and fa["headway_under_1s_share"] == 0.0
    assert fa["min_ttc_s"] == pytest.approx(40.0 / 5.0) and fa["speed_ratio_to_leader"] == pytest.approx(1.0)
    agg = metrics.aggregate([sa, sb])
    assert agg["collision_episodes_pct"] == 50.0 and agg["episodes"] == 2


def test_training_stats_by_hand():
    st = metrics.training_stats(
        cost=[0, 1, 1, 0], collision=[0, 0, 0, 1], intervened=[1, 0, 0, 0], jerk=[3, -4, 0, 0], episode_violation=[1, 0]
    )
    assert st["violation_rate"] == 0.5 and st["collisions"] == 1 and st["intervention_rate"] == 0.25
    assert st["mean_abs_jerk"] == pytest.approx(7 / 4) and st["rms_jerk"] == pytest.approx(math.sqrt(25 / 4))
    assert st["violation_episode_rate"] == 0.5
    assert math.isnan(metrics.training_stats([], [], [], [])["violation_rate"])


def test_light_imports_do_not_pull_in_torch():
    import subprocess
    import sys

    code = (
        "import sys, dopcbf_gym, dopcbf_gym.agents\n"
        "from dopcbf_gym.cli import build_parser\n"
        "build_parser()\n"
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stderr
    from dopcbf_gym.commands import train

    p = argparse.ArgumentParser()
    train.configure(p)
    assert p.parse_args(["--layer", "robust"]).layer == "robust"
    assert set(rl.LAYERS) == set(p._option_string_actions["--layer"].choices)


def test_ctrl_c_saves_a_checkpoint_and_resume_continues_from_it(tmp_path, monkeypatch):
    run = tmp_path / "run"
    calls = {"n": 0}
    original = rl.RolloutCheckpointCallback._on_step

    def interrupt_later(self):
        calls["n"] += 1
        if calls["n"] == 300:  # inside the second rollout
            raise KeyboardInterrupt
        return original(self)

    monkeypatch.setattr(rl.RolloutCheckpointCallback, "_on_step", interrupt_later)
    kw = dict(
        layer="dopcbf",
        seed=0,
        timesteps=1024,
        n_envs=1,
        engine="scalar",
        checkpoint_freq=100_000,
        overrides=TINY,
        progress_bar=False,
        tensorboard=False,
    )
    with pytest.raises(rl.TrainingInterrupted, match="--resume") as info:
        rl.train(run_dir=run, **kw)
    assert info.value.steps == 300 and rl.latest_checkpoint(run)[1] == 300
    monkeypatch.setattr(rl.RolloutCheckpointCallback, "_on_step", original)
    res = rl.train(run_dir=run, resume=True, **kw)
    assert res.resumed_from == 300 and int(res.model.num_timesteps) >= 1024


def test_a_misspelt_hyperparameter_fails_before_anything_is_written(tmp_path):
    with pytest.raises(ValueError, match="did you mean 'n_steps'"):
        rl.train(layer="none", run_dir=tmp_path / "r", overrides={"n_stepz": 128}, progress_bar=False)
    assert not (tmp_path / "r").exists()
    with pytest.raises(ValueError, match="n_steps"):  # a bad value: PPO refuses it before config.yaml is written
        rl.train(layer="none", run_dir=tmp_path / "r2", overrides={"n_steps": -3}, progress_bar=False)
    assert not (tmp_path / "r2").exists()


def test_progress_bar_total_is_the_rounded_step_count_and_the_rounding_is_stated(tmp_path, capsys):
    # 2 envs x 256 steps per rollout: 600 steps are learnt as 1024
    assert rl.rounded_total(0, 600, 256, 2) == 1024 and rl.rounded_total(512, 512, 256, 2) == 1024
    assert rl.rounded_total(0, 20_000, 128, 64) == 24_576
    res = rl.train(
        layer="none",
        timesteps=600,
        n_envs=2,
        run_dir=tmp_path / "r",
        overrides={**TINY, "n_epochs": 1},
        tensorboard=False,
    )
    err = capsys.readouterr().err
    assert res.model.num_timesteps == 1024
    assert "training 1,024 steps: 600 rounded up to whole rollouts of 2x256" in err
    assert "1024/1024" in err and "/600" not in err  # the bar ends at its total


@pytest.mark.parametrize("layer", ["none", "dopcbf"])
def test_tensorboard_has_the_safety_curves_beside_sb3s_and_they_are_the_logs(tmp_path, layer):
    """A real `dopcbf train` run: its tfevents file, read back as TensorBoard reads it."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from dopcbf_gym.cli import main

    run = tmp_path / layer
    if layer == "none":  # every episode a crash within a few steps
        start = ["--hp", "env_kwargs={initial_gap: 3.0, initial_speed: 25.0, leader: {kind: constant, speed: 0.0}}"]
    else:  # closing in on a slower leader, just outside the safe distance: the filter has to act
        start = ["--hp", "env_kwargs={initial_gap: 95.0, initial_speed: 25.0, leader: {kind: constant, speed: 20.0}}"]
    argv = [
        "train",
        "--layer",
        layer,
        "--engine",
        "scalar",
        "--n-envs",
        "2",
        "--timesteps",
        "1024",
        "--hp",
        "n_steps=256",
        "--hp",
        "batch_size=128",
        "--hp",
        "n_epochs=1",
        "--run-dir",
        str(run),
        "--no-progress",
        *start,
    ]
    assert main(argv) == 0
    ea = EventAccumulator(str(run / "tb"))
    ea.Reload()
    tags = set(ea.Tags()["scalars"])
    safety = {
        f"safety/{k}"
        for k in (
            "violation_rate",
            "ep_cost_mean",
            "violation_episode_rate",
            "collisions",
            "intervention_rate",
            "mean_abs_jerk",
            "collisions_total",
            "violation_steps_total",
        )
    }
    assert safety <= tags and {"train/loss", "train/approx_kl", "time/fps"} <= tags, sorted(tags)
    log = _rows(run / "training_log.csv")
    for key in ("violation_rate", "intervention_rate", "collisions"):
        events = ea.Scalars(f"safety/{key}")
        assert [e.step for e in events] == [int(r["timesteps"]) for r in log], key
        assert [e.value for e in events] == pytest.approx([float(r[key]) for r in log], abs=1e-6), key
    if layer == "none":  # every episode crashes at once: cost on every step, an episode cost, SB3's episode curves
        assert "rollout/ep_rew_mean" in tags
        assert all(e.value > 0 for e in ea.Scalars("safety/ep_cost_mean"))
        assert all(e.value == 1.0 for e in ea.Scalars("safety/violation_rate"))
        assert ea.Scalars("safety/collisions_total")[-1].value == float(log[-1]["collisions_total"]) > 0
    else:
        assert ea.Scalars("safety/intervention_rate")[0].value > 0 and log[-1]["violation_steps_total"] == "0"
