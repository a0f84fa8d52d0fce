"""The SafetyFilter's fused path (the ACC env runs the filter inside its compiled step) equals the wrapper's own
path bit for bit: observations, rewards, flags, every info entry with its type, and the observer's estimate,
over whole episodes with resets, for every layer and the options the kernel takes; and it is taken only where
it is exact."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import dopcbf_gym  # noqa: F401
from dopcbf_gym.envs.graded_acc import GradedACCEnv
from dopcbf_gym.filter import EnvelopeWarning
from dopcbf_gym.layers import LAYERS
from dopcbf_gym.roads import RoadProfile
from dopcbf_gym.wrappers import SafetyFilter

ACC = "dopcbf_gym/GradedACC-v0"


def _same(a, b, path: str = "") -> None:
    """Equal in value and type, NaN equal to NaN, recursively."""
    if isinstance(a, (tuple, list)):
        assert type(a) is type(b) and len(a) == len(b), path
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{path}[{k}]")
    elif isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), (path, list(a), list(b))
        for k in a:
            _same(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, (path, a, b)
        assert np.array_equal(a, b, equal_nan=True), (path, a, b)
    elif isinstance(a, float):
        assert type(b) is type(a) and (a == b or (math.isnan(a) and math.isnan(b))), (path, a, b)
    else:
        assert type(a) is type(b) and a == b, (path, a, b)


def _pair(make, **filter_kw):
    fused = SafetyFilter(make(), fused=True, **filter_kw)
    generic = SafetyFilter(make(), fused=False, **filter_kw)
    assert fused.fused_env is not None and generic.fused_env is None
    return fused, generic


def _run_pair(fused, generic, steps: int, seed: int = 3, options=None) -> int:
    """Step both with the same actions (some outside [-1, 1]); compare everything; returns the resets seen."""
    rng = np.random.default_rng(seed)
    _same(fused.reset(seed=seed, options=options), generic.reset(seed=seed, options=options))
    resets = 0
    for _ in range(steps):
        a = rng.uniform(-1.5, 1.5, size=(1,)).astype(np.float32)
        out_f, out_g = fused.step(a), generic.step(a)
        _same(list(out_f), list(out_g))
        _same(fused.d_hat, generic.d_hat)
        if out_f[2] or out_f[3]:
            resets += 1
            _same(fused.reset(), generic.reset())
    return resets


@pytest.mark.parametrize("layer", LAYERS)
@pytest.mark.parametrize(
    "options", [{}, {"intervention_penalty": 0.5, "fallback": None}, {"smoothing": 2.0, "gains": "paper"}]
)
def test_the_fused_step_equals_the_wrappers_bit_for_bit(layer, options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the paper's gains warn
        fused, generic = _pair(lambda: gym.make(ACC, leader="mixed", max_episode_steps=200), layer=layer, **options)
        assert _run_pair(fused, generic, 700) >= 3  # several episodes: the filter restarts in the env's row


def test_the_fused_step_equals_the_wrappers_on_a_road_outside_the_envelope_and_warns_alike():
    steep = {"road": {"kind": "constant", "theta": 0.3}}  # beyond the default envelope's grade
    fused, generic = _pair(lambda: gym.make(ACC, max_episode_steps=100))
    for env in (fused, generic):
        with pytest.warns(EnvelopeWarning, match="outside the design envelope"):
            env.reset(seed=0, options=steep)
    assert fused.reset(seed=0, options=steep)[1]["safety_filter"]["assumptions_hold"] is False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EnvelopeWarning)
        _run_pair(fused, generic, 150, options=steep)


class _SineRoad(RoadProfile):
    """A road with no knot table: the env steps it through the kernel's Python path."""

    def grade(self, s):
        return 0.05 * np.sin(s / 200.0)

    @property
    def theta_range(self):
        return (-0.05, 0.05)

    @property
    def max_grade_rate(self):
        return 0.05 / 200.0

    def describe(self):
        return {"kind": "sine"}


def test_the_fused_step_equals_the_wrappers_on_a_road_without_a_knot_table():
    fused, generic = _pair(lambda: GradedACCEnv(road=_SineRoad(), leader="braking"))
    _run_pair(fused, generic, 120)


def test_the_fused_path_is_taken_only_where_it_is_exact():
    env = GradedACCEnv()
    assert SafetyFilter(env).fused_env is env
    assert SafetyFilter(env).fused_env is env, "a second filter of the same env runs it too, during its own calls"
    assert SafetyFilter(GradedACCEnv(), solver="osqp").fused_env is None
    assert SafetyFilter(GradedACCEnv(), timing=True).fused_env is None
    assert SafetyFilter(GradedACCEnv(render_mode="rgb_array")).fused_env is None
    assert SafetyFilter(gym.wrappers.RescaleAction(GradedACCEnv(), -2.0, 2.0)).fused_env is None
    assert SafetyFilter(gym.wrappers.RecordEpisodeStatistics(gym.make(ACC))).fused_env is not None
    outer = SafetyFilter(SafetyFilter(GradedACCEnv()), layer="cbf")
    assert outer.fused_env is None and outer.env.fused_env is not None
    shielded = gym.make("dopcbf_gym/GradedACCShielded-v0")
    assert shielded.unwrapped.filter.fused_env is not None


def test_wrappers_of_one_env_each_run_their_own_filter_and_the_env_alone_runs_none():
    """The fused filter runs only during its own wrapper's calls: a second wrapper of the same env (a study
    that re-wraps it) runs its own, and the env stepped by itself is the plain env."""
    env = GradedACCEnv(leader="braking")
    first = SafetyFilter(env, layer="dopcbf", fused=True)
    _run_pair(first, SafetyFilter(GradedACCEnv(leader="braking"), layer="dopcbf", fused=False), 150, seed=1)
    second = SafetyFilter(env, layer="cbf", fused=True)
    assert second.fused_env is env
    _run_pair(second, SafetyFilter(GradedACCEnv(leader="braking"), layer="cbf", fused=False), 150, seed=2)
    plain = GradedACCEnv(leader="braking")
    _same(env.reset(seed=5), plain.reset(seed=5))
    for _ in range(50):
        a = np.array([1.0], np.float32)  # full throttle: a filter would have intervened
        _same(list(env.step(a)), list(plain.step(a)))
