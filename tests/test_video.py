"""Videos: a shipped policy unshielded and shielded, written as MP4 and read back (needs the video extra)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("imageio_ffmpeg", reason="videos need the video extra (imageio, imageio-ffmpeg)")
import imageio.v2 as iio  # noqa: E402

from dopcbf_gym.agents import rl  # noqa: E402
from dopcbf_gym.cli import main  # noqa: E402
from dopcbf_gym.rl_benchmark.acc import FILTER_GAINS  # noqa: E402
from dopcbf_gym.video import CAPTION_PX, record_comparison  # noqa: E402

POLICY = rl.shipped_policies_dir() / "acc" / "ppo_none_s0"  # trained without the filter


def _read(path):
    reader = iio.get_reader(str(path))
    frames = [f for f in reader]
    return reader.get_meta_data(), frames


def test_a_video_shows_the_same_policy_unshielded_on_top_and_shielded_below(tmp_path):
    seed = rl.heldout_roads(1)[0]
    res = record_comparison(
        rl.load_policy(POLICY),
        tmp_path / "v.mp4",
        ("none", "dopcbf"),
        seed=seed,
        env_kwargs={"leader": "constant"},
        gains=FILTER_GAINS,
        seconds=1.0,
        title="ppo_none_s0",
    )
    meta, frames = _read(res.path)
    assert res.frames == len(frames) == 11 and res.fps == meta["fps"] == 10.0 and meta["codec"] == "h264"
    assert frames[0].shape == (res.height, res.width, 3) == (2 * (CAPTION_PX + 400), 720, 3)
    assert res.bytes == res.path.stat().st_size > 0 and not list(tmp_path.glob(".v*"))  # atomic: no temporary left
    panel = CAPTION_PX + 400
    for top in (0, panel):  # each panel starts with its dark caption strip, then the white frame
        assert frames[5][top + 5 : top + CAPTION_PX - 5, 400:].mean() < 80
        assert frames[5][top + CAPTION_PX + 5 : top + CAPTION_PX + 10, :].mean() > 200
    assert not np.array_equal(frames[-1][:panel], frames[-1][panel:])  # two different episodes
    assert res.episodes["dopcbf"]["interventions"] > 0 and res.episodes["none"]["interventions"] == 0
    assert res.episodes["none"]["steps"] == res.episodes["dopcbf"]["steps"] == 10


def test_eval_video_writes_the_mp4_and_says_what_is_in_it(tmp_path, capsys):
    out = tmp_path / "videos" / "ppo.mp4"
    argv = [
        "eval",
        str(POLICY),
        "--roads",
        "1",
        "--scenario",
        "constant",
        "--video",
        str(out),
        "--video-seconds",
        "0.5",
    ]
    assert main(argv) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith(f"wrote {out} (6 frames at 10 fps, 720x860") and "none: 5 steps" in line, line
    assert "dopcbf: 5 steps" in line and len(_read(out)[1]) == 6


def test_eval_video_without_the_extra_fails_before_the_work_and_names_it(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # as if not installed
    out = tmp_path / "new" / "ppo.mp4"
    assert main(["eval", str(POLICY), "--roads", "1", "--video", str(out)]) == 2
    err = capsys.readouterr().err
    assert 'pip install -e ".[video]"' in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "new").exists()
