"""The CLI's error path: one clear line on stderr, a non-zero exit, no traceback (``--debug`` shows it)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from dopcbf_gym import __version__
from dopcbf_gym.cli import build_parser, main


def test_expected_errors_are_one_line_without_traceback(capsys, tmp_path):
    code = main(
        ["benchmark", "--rows", "ppo_none", "--policies", str(tmp_path), "--out", str(tmp_path / "o"), "--no-progress"]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("dopcbf benchmark: error: policies missing") and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_debug_shows_the_traceback(tmp_path):
    with pytest.raises(FileNotFoundError, match="ppo_none_s0"):
        main(["--debug", "benchmark", "--rows", "ppo_none", "--policies", str(tmp_path), "--out", str(tmp_path / "o")])


def test_bad_numbers_are_argparse_errors_and_version_prints():
    r = subprocess.run(
        [sys.executable, "-m", "dopcbf_gym", "benchmark", "--roads", "-5"], capture_output=True, text=True
    )
    assert r.returncode == 2 and "--roads" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "dopcbf_gym", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and __version__ in r.stdout


def test_eval_command_reports_a_run_with_the_benchmark_metrics(tmp_path, capsys):
    import json

    from dopcbf_gym import metrics
    from dopcbf_gym.agents import rl
    from dopcbf_gym.evaluation import evaluate_batched
    from dopcbf_gym.rl_benchmark.acc import FILTER_GAINS

    run = rl.shipped_policies_dir() / "acc" / "ppo_dopcbf_pen_s0"
    out = tmp_path / "eval.json"
    assert main(["eval", str(run), "--roads", "3", "--scenario", "braking", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["layer"] == "dopcbf"  # the layer it was trained with
    direct = metrics.aggregate(
        evaluate_batched(
            rl.load_policy(run), rl.heldout_roads(3), "dopcbf", env_kwargs={"leader": "braking"}, gains=FILTER_GAINS
        )
    )
    assert res["scenarios"]["braking"]["mean_return"] == direct["mean_return"]
    assert "| braking |" in capsys.readouterr().out


def test_missing_policies_leave_no_out_directory(tmp_path):
    out = tmp_path / "o"
    assert main(["benchmark", "--rows", "ppo_none", "--policies", str(tmp_path / "nope"), "--out", str(out)]) == 2
    assert not out.exists()


@pytest.mark.parametrize(
    "argv, work",
    [
        (["perf", "--quick", "--out", "{bad}/perf.json"], "dopcbf_gym.perf.run_benchmarks"),
        (
            ["perf", "--quick", "--table", "{bad}/t.md", "--out", "{tmp}/b.json"],
            "dopcbf_gym.perf.run_benchmarks",
        ),
        (["reproduce", "--quick", "--out", "{bad}"], "dopcbf_gym.experiments.reproduce.reproduce"),
        (["highway", "--episodes", "1", "--out", "{bad}"], "dopcbf_gym.experiments.highway.run_episode"),
        (["train", "--run-dir", "{bad}"], "dopcbf_gym.agents.rl.train"),
        (
            ["eval", "dopcbf_gym/data/policies/acc/ppo_none_s0", "--json", "{bad}/e.json"],
            "dopcbf_gym.evaluation.evaluate_batched",
        ),
        (["benchmark", "--rows", "idm", "--out", "{bad}"], "dopcbf_gym.rl_benchmark.run.evaluate_all"),
        (["stress", "--episodes", "1", "--out", "{bad}"], "dopcbf_gym.stress.run_job"),
    ],
)
def test_unwritable_outputs_fail_before_the_work(tmp_path, capsys, monkeypatch, argv, work):
    import importlib

    module, name = work.rsplit(".", 1)
    monkeypatch.setattr(importlib.import_module(module), name, lambda *a, **k: pytest.fail("measured"))
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    bad = blocker / "sub"  # a directory under a regular file cannot be created (even by root)
    argv = [a.format(bad=bad, tmp=tmp_path) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"dopcbf {argv[0]}: error: cannot create output directory {bad}" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]  # nothing else was written


def test_a_failed_command_removes_what_it_created_and_only_that(tmp_path):
    argv = ["train", "--layer", "none", "--timesteps", "512", "--hp", "n_steps=-4", "--no-progress"]
    new = tmp_path / "new" / "run"
    assert main([*argv, "--run-dir", str(new)]) == 2
    assert not (tmp_path / "new").exists()
    given = tmp_path / "given"
    given.mkdir()
    (given / "notes.txt").write_text("mine")
    assert main([*argv, "--run-dir", str(given)]) == 2
    assert (given / "notes.txt").read_text() == "mine"


def _subparsers():
    import argparse

    from dopcbf_gym.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


def test_every_command_help_shows_defaults_choices_and_its_docs_page():
    import argparse
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    commands = _subparsers()
    assert set(commands) == {
        "benchmark",
        "train",
        "eval",
        "reproduce",
        "perf",
        "highway",
        "quadrotor",
        "sweep",
        "stress",
    }
    for name, p in commands.items():
        text = p.format_help()
        page = re.search(r"docs: (\S+)\s*$", text)
        assert page and (root / page.group(1)).is_file(), (name, text[-200:])
        assert not re.search(r"[(\[]'", text), f"{name}: a Python tuple or list in the help"
        options = " ".join(text.split("options:", 1)[1].split())
        formatter = p._get_formatter()
        for action in p._actions:
            if isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
                continue
            what = f"{name} {action.option_strings or action.dest}"
            assert action.help, f"{what}: no help text"
            if not action.option_strings:
                continue
            if action.choices is not None:  # as {a,b,c}, or listed in the help text
                assert "{" + ",".join(action.choices) + "}" in text or ", ".join(action.choices) in options, what
            d = action.default
            if action.nargs == 0 or d is None or d == []:
                continue
            block = " ".join(formatter._format_action(action).split())  # this option's lines of the help
            assert block in options, what
            if "default" in action.help.lower() and "%(default)" not in action.help:
                assert "default:" in block, what  # the help states its default in words (e.g. "default: all")
                continue
            shown = " ".join(map(str, d)) if isinstance(d, list) else str(d)
            if isinstance(d, tuple):  # a parsed string default (e.g. --sigmas): shown as typed
                shown = ""
            assert f"default: {shown}" in block, f"{what}: default {d!r} not shown in {block!r}"


def test_commands_that_load_runs_say_that_their_files_and_the_compile_cache_are_pickles():
    from pathlib import Path

    commands = _subparsers()
    for name, loaded in (("eval", "model.zip"), ("train", "vecnormalize_<n>_steps.pkl")):
        text = " ".join(commands[name].format_help().split())
        assert f"{loaded}" in text and "are pickles, and loading a pickle runs code stored in it" in text, name
        assert "compile cache" in text and "private to the user (mode 0o700)" in text, name
        assert text.rstrip().endswith("docs: docs/rl.md"), name
    root = Path(__file__).resolve().parents[1]
    for page in ("README.md", "docs/rl.md"):
        text = " ".join((root / page).read_text().split())
        assert "runs code stored in it" in text and "mode 0o700" in text and "DOPCBF_CACHE_DIR" in text, page


def test_debug_is_accepted_after_the_command_as_every_error_line_suggests(tmp_path, capsys):
    argv = ["benchmark", "--rows", "ppo_none", "--policies", str(tmp_path), "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    assert "(--debug shows the traceback)" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="ppo_none_s0"):
        main([*argv, "--debug"])
    with pytest.raises(FileNotFoundError, match="ppo_none_s0"):
        main([argv[0], "--debug", *argv[1:]])
    assert main(argv) == 2  # and without it, still the one line


def test_a_misspelt_option_is_named_with_its_closest_spelling_not_taken_for_a_positional(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["eval", "--roadz", "3", "dopcbf_gym/data/policies/acc/ppo_none_s0"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.strip().endswith(
        "dopcbf eval: error: unknown option --roadz (did you mean --roads?)"
    )
    with pytest.raises(SystemExit):
        main(["--debgu", "perf"])
    assert "unknown option --debgu (did you mean --debug?)" in capsys.readouterr().err
    # every command: its first long option misspelt by a doubled last letter
    for name, p in _subparsers().items():
        option = next(
            s for a in p._actions for s in a.option_strings if s.startswith("--") and s not in ("--help", "--debug")
        )
        with pytest.raises(SystemExit):
            main([name, option + option[-1], "3"])
        assert (
            f"dopcbf {name}: error: unknown option {option + option[-1]} (did you mean {option}?)"
            in capsys.readouterr().err
        )
    # unique prefixes stay allowed, as in argparse, and values that look like negative numbers are values
    args = build_parser().parse_args(["train", "--timestep", "5", "--hp", "ent_coef=-0.1"])
    assert args.timesteps == 5 and args.hp == [("ent_coef", -0.1)]


def test_a_hyperparameter_of_the_wrong_type_is_named_with_the_type_it_needs(tmp_path, capsys):
    from dopcbf_gym.agents import rl

    run = tmp_path / "run"
    assert main(["train", "--hp", "n_steps=abc", "--run-dir", str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert (
        err
        == "dopcbf train: error: hyperparameter 'n_steps' must be an int, got 'abc' (str) (--debug shows the traceback)"
    )
    assert not run.exists()
    for overrides, match in (
        ({"learning_rate": "fast"}, "'learning_rate' must be a number or a schedule"),
        ({"gamma": True}, "'gamma' must be a number, got True"),
        ({"policy_kwargs": [64]}, "'policy_kwargs' must be a mapping or null"),
        ({"n_envs": 2.5}, "'n_envs' must be an int, got 2.5"),
        ({"normalize": "yes please"}, "'normalize' must be a bool"),
    ):
        with pytest.raises(TypeError, match=match):
            rl.TrainConfig.resolve(overrides=overrides)
    bad = tmp_path / "hp.yml"
    bad.write_text("dopcbf_gym/GradedACC-v0:\n  batch_size: '64'\n")
    with pytest.raises(TypeError, match=r"'batch_size' must be an int, got '64' \(str\) for .* in .*hp\.yml"):
        rl.TrainConfig.resolve(hyperparams_file=bad)
    cfg = rl.TrainConfig.resolve(overrides={"learning_rate": 1e-4, "clip_range_vf": None, "n_epochs": 3})
    assert cfg.hyperparams["n_epochs"] == 3
    hp = build_parser().parse_args(["train", "--hp", "learning_rate=1e-4"]).hp
    assert hp == [("learning_rate", 1e-4)]  # YAML 1.1 reads 1e-4 as a string
