"""Run directories under faults: missing normalisation, damaged model files, half-written checkpoints."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dopcbf_gym.agents import rl
from dopcbf_gym.cli import main

SHIPPED = "ppo_dopcbf_pen_s0"  # trained on normalised observations (config.yaml: normalize: true)
OBS = np.array([[70.0, 20.0, 0.0, 3.5, 0.0], [40.0, 18.0, 1.0, 2.2, -0.02]], np.float32)


def _shipped_copy(tmp_path: Path) -> Path:
    run = tmp_path / SHIPPED
    shutil.copytree(rl.shipped_policies_dir() / "acc" / SHIPPED, run)
    return run


def _cli_error(capsys, argv: list[str]) -> str:
    """Run the CLI, which must fail with exactly one error line and no traceback; that line."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


def test_a_normalised_run_without_its_normalisation_is_refused(tmp_path, capsys):
    run = _shipped_copy(tmp_path)
    assert "normalize: true" in (run / "config.yaml").read_text() and not (run / "vecnormalize.pkl").exists()
    rl.load_policy(run)  # whole: loads
    (run / "obs_norm.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"normalize: true.*obs_norm\.json nor vecnormalize\.pkl"):
        rl.load_policy(run)
    line = _cli_error(capsys, ["eval", str(run), "--roads", "1", "--scenario", "constant"])
    assert line.startswith("dopcbf eval: error:") and "obs_norm.json" in line and str(run) in line


def test_a_run_trained_without_normalisation_loads_without_the_files(tmp_path):
    run = _shipped_copy(tmp_path)
    with_norm = rl.load_policy(run)(OBS)
    (run / "obs_norm.json").unlink()
    cfg = run / "config.yaml"
    cfg.write_text(cfg.read_text().replace("normalize: true", "normalize: false"))
    policy = rl.load_policy(run)
    assert policy.normalizer is None
    assert not np.array_equal(policy(OBS), with_norm)  # what a missing file silently did to a normalised run


@pytest.mark.parametrize("cut", [0.6, 0.95])  # SB3 reads a zip inside the zip: "No data found"
def test_a_truncated_model_zip_is_one_clear_error_naming_the_file(tmp_path, capsys, cut, trained):
    run = tmp_path / "run"
    shutil.copytree(trained, run)
    model = run / "model.zip"
    blob = model.read_bytes()
    model.write_bytes(blob[: int(len(blob) * cut)])
    rl.load_policy(run)  # its actor.npz is whole: the run still loads, without the model pickle
    with pytest.raises(ValueError, match="not a whole PPO model file") as info:
        rl.load_policy(run, fast=False)
    assert str(model) in str(info.value)
    line = _cli_error(capsys, ["eval", str(model), "--roads", "1", "--scenario", "constant"])
    assert str(model) in line and "not a whole PPO model file" in line


# --- checkpoints: complete or absent; resume from the newest complete one ---------------------------
TRAIN = [
    "train",
    "--layer",
    "none",
    "--n-envs",
    "1",
    "--hp",
    "n_steps=128",
    "--hp",
    "batch_size=64",
    "--hp",
    "n_epochs=1",
    "--checkpoint-freq",
    "128",
    "--no-progress",
    "--no-tensorboard",
]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A real `dopcbf train` run of 512 steps with normalised observations: checkpoints at 256, 384, 512."""
    run = tmp_path_factory.mktemp("train") / "run"
    assert main([*TRAIN, "--timesteps", "512", "--run-dir", str(run)]) == 0
    assert [(n, problem) for n, _, problem in rl.checkpoints(run)] == [(512, None), (384, None), (256, None)]
    return run


def _log_steps(run: Path) -> list[int]:
    return [int(float(t)) for t in rl.read_training_log(run / "training_log.csv")["timesteps"]]


DAMAGE = {
    # the state between the model's and the normalisation's save, as caught on disk during a live run
    "vecnormalize_missing": (lambda ck: (ck / "vecnormalize_512_steps.pkl").unlink(), "no vecnormalize_512_steps.pkl"),
    "zip_truncated": (
        lambda ck: (ck / "model_512_steps.zip").write_bytes((ck / "model_512_steps.zip").read_bytes()[:50_000]),
        "model_512_steps.zip has 50000 bytes, its manifest says",
    ),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_resume_skips_a_half_written_newest_checkpoint_and_says_why(trained, tmp_path, capsys, damage):
    run = tmp_path / "run"
    shutil.copytree(trained, run)
    corrupt, reason = DAMAGE[damage]
    corrupt(run / "checkpoints")
    assert rl.latest_checkpoint(run)[1] == 384
    capsys.readouterr()
    assert main([*TRAIN, "--timesteps", "640", "--run-dir", str(run), "--resume"]) == 0
    err = capsys.readouterr().err
    assert f"resuming {run} from its checkpoint at 384 env steps; skipped newer checkpoint(s): 512 steps: " in err
    assert reason in err
    info = json.loads((run / "train_info.json").read_text())
    assert info["resumed_from"] == 384 and info["num_timesteps"] == 640
    assert _log_steps(run) == [128, 256, 384, 512, 640]  # the rows after the checkpoint were learnt again
    assert [(n, problem) for n, _, problem in rl.checkpoints(run)] == [(640, None), (512, None), (384, None)]
    rl.load_policy(run)


def test_resume_with_only_damaged_complete_checkpoints_refuses_rather_than_restart(trained, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(trained, run)
    for p in (run / "checkpoints").glob("checkpoint_*.json"):
        p.unlink()  # an older version's checkpoints (no manifests) ...
    for p in (run / "checkpoints").glob("model_*.zip"):
        p.write_bytes(p.read_bytes()[:50_000])  # ... damaged since
    line = _cli_error(capsys, [*TRAIN, "--timesteps", "640", "--run-dir", str(run), "--resume"])
    assert "no checkpoint of" in line and "can be loaded" in line and "model_512_steps.zip" in line
    assert (run / "model.zip").exists() and json.loads((run / "train_info.json").read_text())["num_timesteps"] == 512


def test_a_training_killed_by_sigkill_resumes_from_its_newest_complete_checkpoint(tmp_path, capsys):
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen(
        [sys.executable, "-m", "dopcbf_gym", *TRAIN, "--timesteps", "8192", "--run-dir", str(run)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    ck, caught, deadline = run / "checkpoints", "", time.monotonic() + 180
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            names = set(os.listdir(ck)) if ck.is_dir() else set()
            models = [n for n in names if n.startswith("model_")]
            # kill it mid-checkpoint: best between its model's save and its normalisation's (the state the
            # issue caught on disk); else while a save's temporary file is being written
            half = [n for n in models if n.replace("model", "vecnormalize", 1)[:-4] + ".pkl" not in names]
            writing = [n for n in names if n.startswith(".")]
            if len(models) >= 2 and (half or (writing and len(models) >= 6) or len(models) >= 10):
                caught = (half or writing or ["between checkpoints"])[0]
                break
            time.sleep(0.0005)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert caught and proc.returncode == -signal.SIGKILL, "the run ended before it was killed"
    newest = rl.latest_checkpoint(run)
    assert newest is not None
    target = newest[1] + 256
    assert main([*TRAIN, "--timesteps", str(target), "--run-dir", str(run), "--resume"]) == 0
    assert f"from its checkpoint at {newest[1]} env steps" in capsys.readouterr().err, caught
    assert json.loads((run / "train_info.json").read_text())["num_timesteps"] == target
    assert all(problem is None for _, _, problem in rl.checkpoints(run))
    assert not [n for n in os.listdir(ck) if n.startswith(".")]  # the killed save's temporary file is gone
    steps = _log_steps(run)
    assert steps == list(range(128, target + 1, 128)), steps


@pytest.mark.parametrize("state", ["empty", "missing", "other files", "empty config"])
def test_resume_on_a_directory_without_a_run_is_one_error_line_and_leaves_it_as_it_was(tmp_path, capsys, state):
    run = tmp_path / "run"
    if state != "missing":
        run.mkdir()
    if state == "other files":
        (run / "notes.txt").write_text("x")
    if state == "empty config":
        (run / "config.yaml").write_text("")
    before = sorted(p.name for p in run.iterdir()) if run.exists() else None
    line = _cli_error(capsys, [*TRAIN, "--run-dir", str(run), "--resume"])
    assert line.startswith("dopcbf train: error: --resume:") and str(run) in line and "from 0 steps" not in line
    expected = {
        "empty": "is empty: there is no run to resume; without --resume a new run starts there",
        "missing": "is empty: there is no run to resume",  # the command made it to check it, then removed it
        "other files": "has no config.yaml (not a run directory)",
        "empty config": "config.yaml is empty: not the configuration of a run",
    }[state]
    assert expected in line, line
    assert (sorted(p.name for p in run.iterdir()) if run.exists() else None) == before
