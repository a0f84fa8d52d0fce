"""Videos of an agent on the ACC env, unshielded and shielded side by side (``dopcbf eval RUN_DIR --video``).

:func:`record_comparison` runs one policy on the same road and leader once per safety layer, in lockstep,
renders each env's frame (:mod:`dopcbf_gym.envs.render`) under a caption naming its layer, stacks them
(the first layer on top) and writes an H.264 MP4 at the env's ``render_fps`` (10 frames per second: real
time). An episode that ends early (a collision) keeps its last frame, marked, to the end. Writing needs the
``video`` extra (``pip install -e ".[video]"``: imageio and imageio-ffmpeg, which ships an ffmpeg binary);
the file is written atomically (:func:`dopcbf_gym.io.atomic_save`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.layers import LAYERS

#: what each layer's caption calls it
LAYER_NAMES = {
    "none": "unshielded: no safety filter",
    "dopcbf": "shielded: DOp-CBF",
    "docbf": "shielded: DO-CBF",
    "cbf": "shielded: regular CBF (ignores the grade)",
    "robust": "shielded: robust worst case",
}
CAPTION_PX = 30


@dataclass(frozen=True)
class VideoResult:
    """What :func:`record_comparison` wrote: the file, its frames and size, and per layer what its episode did."""

    path: Path
    frames: int
    fps: float
    width: int
    height: int
    bytes: int
    episodes: dict[str, dict[str, Any]] = field(default_factory=dict)


def record_comparison(
    policy: Callable[[np.ndarray], np.ndarray],
    path: str | os.PathLike,
    layers: Sequence[str] = ("none", "dopcbf"),
    *,
    seed: int,
    env_kwargs: Mapping[str, Any] | None = None,
    gains: Any = None,
    seconds: float = 30.0,
    title: str = "",
) -> VideoResult:
    """One episode of ``policy`` per layer of ``layers`` on the road and leader of ``reset(seed=seed)``, as a video.

    ``policy``: ``obs (N, 5) -> action (N, 1)`` (e.g. :func:`dopcbf_gym.agents.rl.load_policy`);
    ``env_kwargs``: the env's keys (``leader``, ``env_preset``, ...); ``gains``: the filter's; ``seconds``: how much
    of the episode (at most the episode's 100 s); ``title``: the agent's name, in every caption.
    """
    from dopcbf_gym.agents.envs_factory import MAX_EPISODE_STEPS, make_env
    from dopcbf_gym.io import atomic_save

    layers = [V.choice("layer", layer, LAYERS) for layer in layers]
    if not layers:
        raise ValueError("layers must name at least one safety layer")
    V.positive("seconds", seconds)
    writer_cls = _writer()
    envs = [
        make_env(layer, gains=gains, monitor=False, render_mode="rgb_array", **dict(env_kwargs or {}))
        for layer in layers
    ]
    fps = float(envs[0].unwrapped.metadata["render_fps"])
    steps = min(int(round(seconds * fps)), MAX_EPISODE_STEPS)
    obs = [env.reset(seed=int(seed))[0] for env in envs]
    captions = [_caption(f"{LAYER_NAMES[layer]}{' | ' + title if title else ''}") for layer in layers]
    done = [False] * len(envs)
    last = [_frame(env) for env in envs]
    episodes = {layer: {"steps": 0, "violation_steps": 0, "collision": False, "interventions": 0} for layer in layers}
    frames = 0

    def write(tmp: str) -> None:
        nonlocal frames
        with writer_cls(tmp, fps) as out:
            for t in range(steps + 1):
                if t > 0:
                    for i, env in enumerate(envs):
                        if done[i]:
                            continue
                        obs[i], _, terminated, truncated, info = env.step(policy(obs[i][None])[0])
                        ep = episodes[layers[i]]
                        ep["steps"] += 1
                        ep["violation_steps"] += int(info["cost"] > 0)
                        ep["collision"] |= bool(info["collision"])
                        ep["interventions"] += int(info["safety_filter"]["intervened"] and layers[i] != "none")
                        done[i] = bool(terminated or truncated)
                        last[i] = _frame(env)
                out.append(
                    np.concatenate(
                        [part for cap, frame in zip(captions, last, strict=True) for part in (cap, frame)], axis=0
                    )
                )
                frames += 1
                if all(done):
                    break

    atomic_save(write, path, suffix=Path(path).suffix or ".mp4")
    for env in envs:
        env.close()
    h, w = CAPTION_PX * len(layers) + sum(f.shape[0] for f in last), last[0].shape[1]
    return VideoResult(Path(path), frames, fps, w, h, Path(path).stat().st_size, episodes)


def _frame(env: Any) -> np.ndarray:
    return np.asarray(env.render())


def _writer() -> Any:
    """The MP4 writer class (imageio's ffmpeg plugin), or an ``ImportError`` naming the extra to install."""
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401 (the ffmpeg binary)
    except ImportError as exc:
        raise ImportError(
            'writing a video needs imageio and imageio-ffmpeg: pip install -e ".[video]" (or pip install imageio '
            f"imageio-ffmpeg) ({exc})"
        ) from None

    class Writer:
        def __init__(self, path: str, fps: float) -> None:
            self._w = imageio.get_writer(
                path, format="FFMPEG", fps=fps, codec="libx264", quality=7, macro_block_size=2, pixelformat="yuv420p"
            )

        def __enter__(self) -> Writer:
            return self

        def append(self, frame: np.ndarray) -> None:
            self._w.append_data(frame)

        def __exit__(self, *exc: Any) -> None:
            self._w.close()

    return Writer


def _caption(text: str, width_px: int = 720) -> np.ndarray:
    """A ``CAPTION_PX`` high strip with ``text`` (a panel's name), ``(H, W, 3)`` uint8."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_px / 100, CAPTION_PX / 100), dpi=100, facecolor="#20324a")
    fig.text(0.01, 0.5, text, color="white", fontsize=10, fontweight="bold", va="center")
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


__all__ = ["LAYER_NAMES", "VideoResult", "record_comparison"]
