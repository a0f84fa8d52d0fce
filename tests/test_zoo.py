"""rl-baselines3-zoo: it reads the project's hyperparameters (one source: ppo.yml), trains and enjoys the shielded env."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

# importing rl_zoo3 patches gymnasium's TimeLimit for the whole process (rl_zoo3.gym_patches): it is only ever
# imported in subprocesses here, so the other tests keep Gymnasium's own truncation
if importlib.util.find_spec("rl_zoo3") is None:
    pytest.skip("rl-zoo3 is an optional extra (zoo)", allow_module_level=True)

from dopcbf_gym.agents import rl  # noqa: E402
from dopcbf_gym.hyperparams import zoo  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ENV = "dopcbf_gym/GradedACCShielded-v0"
SUBPROCESS_ENV = {**os.environ, "PYTHONPATH": str(ROOT)}

# what rl-zoo3's ExperimentManager makes of a -conf: the PPO keyword arguments (schedules evaluated), n_envs,
# n_timesteps, the normalisation and env kwargs, per env id; and whether reading an entry changed the table
READ = """
import argparse, importlib, json, sys
import dopcbf_gym  # the envs (rl_zoo3.train: --gym-packages dopcbf_gym)
from rl_zoo3.exp_manager import ExperimentManager
config, env_ids, out = sys.argv[1], sys.argv[2].split(","), {}
for env_id in env_ids:
    manager = ExperimentManager(argparse.Namespace(), "ppo", env_id, sys.argv[3], config=config, device="cpu", verbose=0)
    hp, _ = manager.read_hyperparameters()
    kwargs = manager._preprocess_hyperparams(hp)[0]
    kwargs = {k: v(1.0) if callable(v) else v for k, v in kwargs.items()}
    out[env_id] = {"kwargs": kwargs, "n_envs": manager.n_envs, "n_timesteps": manager.n_timesteps,
                   "normalize": manager.normalize, "normalize_kwargs": manager.normalize_kwargs,
                   "env_kwargs": manager.env_kwargs}
if not config.endswith(".yml"):
    out["table_after"] = importlib.import_module(config).hyperparams[env_ids[0]]
print("RESULT " + json.dumps(out))
"""


def _as_rl_zoo3_reads(config: str, tmp_path: Path) -> dict:
    r = subprocess.run(
        [sys.executable, "-c", READ, config, ",".join(zoo.ZOO_ENV_IDS), str(tmp_path)],
        cwd=tmp_path,
        env=SUBPROCESS_ENV,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.split("RESULT ", 1)[1])


@pytest.mark.parametrize("form", ["module", "yml"])
def test_rl_zoo3_parses_the_hyperparameters_into_the_ppo_the_project_trains(form, tmp_path):
    from stable_baselines3 import PPO

    if form == "yml":
        config = str(tmp_path / "ppo.yml")
        assert (
            subprocess.run(
                [sys.executable, "-m", "dopcbf_gym.hyperparams.zoo", config],
                cwd=ROOT,
                env=SUBPROCESS_ENV,
                capture_output=True,
            ).returncode
            == 0
        )
        assert Path(config).read_text().startswith("# generated from dopcbf_gym/hyperparams/ppo.yml")
    else:
        config = "dopcbf_gym.hyperparams.zoo"
    ours = rl.TrainConfig.resolve(layer="dopcbf")  # what `dopcbf train` trains with
    hp = json.loads(json.dumps(ours.hyperparams))
    norm = hp.pop("normalize_kwargs")
    assert hp.pop("normalize") is True
    read = _as_rl_zoo3_reads(config, tmp_path)
    ppo_args = set(PPO.__init__.__code__.co_varnames)
    for env_id in zoo.ZOO_ENV_IDS:
        got = read[env_id]
        assert set(got["kwargs"]) <= ppo_args, set(got["kwargs"]) - ppo_args
        assert got["kwargs"] == hp  # learning_rate and clip_range: constant schedules of the same values
        assert got["n_envs"] == ours.n_envs and got["n_timesteps"] == ours.timesteps
        assert got["normalize"] is True and got["normalize_kwargs"] == {**norm, "gamma": hp["gamma"]}
        assert got["env_kwargs"] == ours.env_kwargs
    if form == "module":  # rl-zoo3 updates the entry it reads in place: the module hands out copies
        assert read["table_after"] == zoo.hyperparams[ENV] and "gamma" not in read["table_after"]["normalize"]


def test_the_zoo_table_is_made_from_ppo_yml_not_copied(tmp_path):
    changed = tmp_path / "ppo.yml"
    changed.write_text(rl.default_hyperparams_path().read_text().replace("n_steps: 128", "n_steps: 96"))
    table = zoo.zoo_hyperparams(changed)
    assert table[ENV]["n_steps"] == table["dopcbf_gym/GradedACC-v0"]["n_steps"] == 96
    assert not set(zoo.PROJECT_ONLY_KEYS) & set(table[ENV])


@pytest.mark.slow
def test_rl_zoo3_trains_and_enjoys_the_shielded_env_with_the_project_hyperparameters(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    common = [
        "--algo",
        "ppo",
        "--env",
        ENV,
        "--gym-packages",
        "dopcbf_gym",
        "-f",
        str(tmp_path / "logs"),
        "--device",
        "cpu",
        "--num-threads",
        "1",
    ]
    train = subprocess.run(
        [
            sys.executable,
            "-m",
            "rl_zoo3.train",
            *common,
            "-conf",
            "dopcbf_gym.hyperparams.zoo",
            "-n",
            "2048",
            "-params",
            "n_envs:4",
            "--seed",
            "0",
            "--eval-freq",
            "-1",
        ],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert train.returncode == 0, train.stderr[-2000:]
    run = tmp_path / "logs" / "ppo" / "dopcbf_gym-GradedACCShielded-v0_1"
    assert (run / "dopcbf_gym-GradedACCShielded-v0.zip").is_file()
    assert (run / "dopcbf_gym-GradedACCShielded-v0" / "vecnormalize.pkl").is_file()
    assert "total_timesteps      | 2048" in train.stdout
    enjoy = subprocess.run(
        [
            sys.executable,
            "-m",
            "rl_zoo3.enjoy",
            *common,
            "--exp-id",
            "1",
            "-n",
            "300",
            "--no-render",
            "--deterministic",
        ],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert enjoy.returncode == 0, enjoy.stderr[-2000:]
    assert "Loading running average" in enjoy.stdout  # the run's observation normalisation
