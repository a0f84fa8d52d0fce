"""The batched engine against N scalar envs (in the scalar SafetyFilter), autoreset, seeding, spaces."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import dopcbf_gym  # noqa: F401  (registers the ids)
from dopcbf_gym.envs.graded_acc import GradedACCEnv
from dopcbf_gym.layers import LAYERS
from dopcbf_gym.roads import KnotRoad, RoadBatch, random_road
from dopcbf_gym.vector import GradedACCVectorEnv
from dopcbf_gym.wrappers.safety_filter import SafetyFilter

ENV_ID = "dopcbf_gym/GradedACC-v0"
N = 4


def scalar_vec(n, filt, solver, max_steps, filter_kw=None, autoreset_mode=AutoresetMode.NEXT_STEP, **kw):
    """The reference: n scalar envs (wrapped in the scalar filter, its own loops: ``fused=False``, not the kernel
    the batched env runs) in Gymnasium's own SyncVectorEnv."""

    def make():
        env = gym.make(ENV_ID, max_episode_steps=max_steps, **kw)
        if filt is None:
            return env
        return SafetyFilter(env, layer=filt, solver=solver, fused=False, **(filter_kw or {}))

    return SyncVectorEnv([make for _ in range(n)], autoreset_mode=autoreset_mode)


def batched_vec(n, filt, solver, max_steps, filter_kw=None, **kw):
    return gym.make_vec(
        ENV_ID,
        num_envs=n,
        vectorization_mode="vector_entry_point",
        layer=filt,
        solver=solver,
        max_episode_steps=max_steps,
        **(filter_kw or {}),
        **kw,
    )


def actions(rng, n, steps):
    """Random actions with bursts of full throttle, so that filters intervene and unfiltered envs crash."""
    a = rng.uniform(-0.4, 1.0, size=(steps, n, 1))
    burst = rng.uniform(size=(steps, n, 1)) < 0.7
    return np.where(burst, 1.0, a).astype(np.float32)


def _f(x):
    return np.asarray(x, dtype=float)


def _compare_infos(i_v, i_r, filt, tol, rows=slice(None)):
    for key in ("D", "v", "v_lead", "s", "t", "u", "jerk", "h_true", "theta", "d", "headway"):
        np.testing.assert_allclose(i_v[key][rows], _f(i_r[key])[rows], rtol=0, atol=tol, err_msg=key)
    np.testing.assert_array_equal(i_v["leader"][rows], np.asarray(i_r["leader"], dtype=object)[rows])
    np.testing.assert_array_equal(i_v["cost"][rows], _f(i_r["cost"])[rows])
    np.testing.assert_array_equal(i_v["collision"][rows], i_r["collision"].astype(bool)[rows])
    for key in ("efficiency", "jerk", "collision", "alive"):
        np.testing.assert_allclose(i_v["reward_terms"][key][rows], _f(i_r["reward_terms"][key])[rows], atol=tol)
    if filt is not None:
        sv, sr = i_v["safety_filter"], i_r["safety_filter"]
        for key in ("u_agent", "u_applied", "d_hat", "theta_hat", "error_bound", "h", "iota"):
            np.testing.assert_allclose(sv[key][rows], _f(sr[key])[rows], rtol=0, atol=tol, err_msg=key)
        for key in ("intervened", "feasible", "assumptions_hold"):
            np.testing.assert_array_equal(sv[key][rows], sr[key].astype(bool)[rows], err_msg=key)
        applied = np.array([np.nan if x is None else float(np.ravel(x)[0]) for x in sr["action_applied"]])
        np.testing.assert_allclose(sv["action_applied"][rows, 0], applied[rows], atol=tol)


def compare_runs(filt, solver, tol, steps=260, max_steps=110, seed=7, filter_kw=None, mode=None, **kw):
    mode = AutoresetMode.NEXT_STEP if mode is None else mode
    ref = scalar_vec(N, filt, solver, max_steps, filter_kw, autoreset_mode=mode, **kw)
    vec = batched_vec(N, filt, solver, max_steps, filter_kw, autoreset_mode=mode, **kw)
    assert vec.metadata["autoreset_mode"] == mode
    o_r, i_r = ref.reset(seed=seed)
    o_v, i_v = vec.reset(seed=seed)
    np.testing.assert_array_equal(o_v, o_r)
    stats = {"terminated": 0, "truncated": 0, "intervened": 0, "autoreset": 0, "final": 0}
    for a in actions(np.random.default_rng(seed), N, steps):
        o_r, r_r, te_r, tr_r, i_r = ref.step(a)
        o_v, r_v, te_v, tr_v, i_v = vec.step(a)
        np.testing.assert_array_equal(te_v, te_r)
        np.testing.assert_array_equal(tr_v, tr_r)
        np.testing.assert_allclose(o_v, o_r, rtol=0, atol=max(tol, 1e-4))  # float32 observations
        np.testing.assert_allclose(r_v, r_r, rtol=0, atol=tol)
        _compare_infos(i_v, i_r, filt, tol)
        if filt is not None:
            stats["intervened"] += int(i_v["safety_filter"]["intervened"].sum())
        done = te_v | tr_v
        if mode == AutoresetMode.SAME_STEP and done.any():  # the episode's last step: cost, h_true, filter info
            np.testing.assert_array_equal(i_v["_final_info"], i_r["_final_info"])
            _compare_infos(i_v["final_info"], i_r["final_info"], filt, tol, rows=done)
            for i in np.flatnonzero(done):
                np.testing.assert_allclose(i_v["final_obs"][i], i_r["final_obs"][i], atol=max(tol, 1e-4))
            stats["final"] += int(done.sum())
            stats["autoreset"] += int(done.sum())
        if mode == AutoresetMode.DISABLED and done.any():
            o_r, i_r = ref.reset(options={"reset_mask": done})
            o_v, i_v = vec.reset(options={"reset_mask": done})
            np.testing.assert_allclose(o_v, o_r, rtol=0, atol=max(tol, 1e-4))
            _compare_infos(i_v, i_r, filt, tol, rows=done)
        stats["terminated"] += int(te_v.sum())
        stats["truncated"] += int(tr_v.sum())
        stats["autoreset"] += int((i_v["t"] == 0.0).sum())
    # the run exercised what it claims to test
    assert stats["autoreset"] > 0
    if filt is None:
        assert stats["terminated"] > 0
    else:
        assert stats["truncated"] > 0
    if filt not in (None, "none"):
        assert stats["intervened"] > 0
    return stats


@pytest.mark.parametrize("filt", [None, *LAYERS])
def test_closed_form_matches_scalar_envs_to_1e9(filt):
    compare_runs(filt, "closed_form", 1e-9)


def test_osqp_path_matches_scalar_osqp_filter():
    compare_runs("dopcbf", "osqp", 1e-7, steps=240)


def test_batched_closed_form_matches_scalar_osqp_reference():
    """The fast path against the reference: closed form (batched) vs OSQP (scalar) to the OSQP tolerance."""
    ref = scalar_vec(N, "dopcbf", "osqp", 1000)
    vec = batched_vec(N, "dopcbf", "closed_form", 1000)
    ref.reset(seed=3)
    vec.reset(seed=3)
    for a in actions(np.random.default_rng(3), N, 80):
        o_r, r_r, *_ = ref.step(a)
        o_v, r_v, *_, i_v = vec.step(a)
        np.testing.assert_allclose(r_v, r_r, atol=1e-7)
        np.testing.assert_allclose(o_v, o_r, atol=1e-4)


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
@pytest.mark.parametrize("filt", [None, "dopcbf"])
def test_every_autoreset_mode_matches_scalar_envs(filt, mode):
    stats = compare_runs(filt, "closed_form", 1e-9, mode=mode)
    assert mode != AutoresetMode.SAME_STEP or stats["final"] > 0


@pytest.mark.parametrize("solver,tol", [("closed_form", 1e-9), ("osqp", 1e-7)])
def test_smoothing_matches_scalar_envs(solver, tol):
    compare_runs("dopcbf", solver, tol, filter_kw={"smoothing": 2.0}, steps=200)


def test_braking_leader_and_fixed_road_match():
    compare_runs("dopcbf", "closed_form", 1e-9, leader={"kind": "braking"}, steps=240)
    compare_runs(None, "closed_form", 1e-9, road="three_section", steps=240)


def test_make_vec_returns_native_env_with_time_limit():
    # the paper's constant leader: a coasting ego never reaches it within the time limit
    env = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", road="flat", env_preset="paper")
    assert isinstance(env, GradedACCVectorEnv)
    assert env.max_episode_steps == 1000 and env.num_envs == 3
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert env.spec is not None and env.spec.id == ENV_ID
    env.reset(seed=0)
    zero = np.zeros((3, 1), dtype=np.float32)
    for k in range(1000):
        _, _, te, tr, _ = env.step(zero)
        assert not te.any()
        assert tr.all() == (k == 999)


def test_spaces_and_info_layout_follow_gymnasium():
    vec = batched_vec(N, "dopcbf", "closed_form", 1000)
    ref = scalar_vec(N, "dopcbf", "closed_form", 1000)
    assert vec.single_action_space == ref.single_action_space
    assert vec.single_observation_space == ref.single_observation_space
    assert vec.action_space == ref.action_space and vec.observation_space == ref.observation_space
    obs, info = vec.reset(seed=1)
    _, info_r = ref.reset(seed=1)
    assert obs.dtype == np.float32 and obs in vec.observation_space

    def keys(d):
        return {k: keys(v) if isinstance(v, dict) else None for k, v in d.items()}

    assert keys(info) == keys(info_r)  # the same keys and `_key` masks at reset
    vec.action_space.seed(0)
    obs, rew, te, tr, info = vec.step(vec.action_space.sample())
    _, _, _, _, info_r = ref.step(ref.action_space.sample())
    assert keys(info) == keys(info_r)
    assert obs in vec.observation_space and rew.dtype == np.float64
    assert te.dtype == np.bool_ and tr.dtype == np.bool_ and te.shape == tr.shape == (N,)
    assert info["_cost"].all() and info["safety_filter"]["_u_applied"].all()


def test_next_step_autoreset_ignores_the_action_and_returns_the_reset():
    vec = batched_vec(2, None, "closed_form", 1000, env_preset="paper")
    vec.reset(seed=0)
    full = np.ones((2, 1), dtype=np.float32)
    for _ in range(400):
        _, _, te, _, info = vec.step(full)
        if te.any():
            break
    assert te.all()  # same initial state and actions: both crash on the same step
    obs_a, rew_a, te_a, tr_a, info_a = vec.step(np.array([[1.0], [-1.0]], dtype=np.float32))
    fresh = GradedACCEnv(env_preset="paper")
    obs0, _ = fresh.reset(seed=0)
    np.testing.assert_array_equal(obs_a[0], obs0)  # the reset state (initial gap, speed), action ignored
    np.testing.assert_array_equal(obs_a[0], obs_a[1])
    assert (rew_a == 0.0).all() and not te_a.any() and not tr_a.any()
    assert (info_a["t"] == 0.0).all() and (info_a["u"] == 0.0).all()


def test_seeding_matches_scalar_envs_seeded_seed_plus_i():
    vec = GradedACCVectorEnv(3)
    vec.reset(seed=11)
    for i in range(3):
        env = GradedACCEnv()
        env.reset(seed=11 + i)
        np.testing.assert_array_equal(vec.sub_env(i).road.theta_knots, env.road.theta_knots)
        th = vec.engine.roads.grade(np.full(3, 1234.5))[i]
        assert th == env.road.grade(1234.5)
    roads = [vec.sub_env(i).road.theta_knots.copy() for i in range(3)]
    assert not np.array_equal(roads[0], roads[1])
    vec.reset(seed=[11, 12, 13])
    assert all(np.array_equal(vec.sub_env(i).road.theta_knots, roads[i]) for i in range(3))
    vec.reset()  # unseeded: each sub-env's generator continues, as a scalar env's does
    env = GradedACCEnv()
    env.reset(seed=11)
    env.reset()
    np.testing.assert_array_equal(vec.sub_env(0).road.theta_knots, env.road.theta_knots)
    with pytest.raises(ValueError, match="length"):
        vec.reset(seed=[1, 2])


def test_same_step_mode_gives_the_final_observation_and_the_same_trajectory():
    nxt = batched_vec(N, "dopcbf", "closed_form", 30)
    same = batched_vec(N, "dopcbf", "closed_form", 30, autoreset_mode="SameStep")
    assert same.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    nxt.reset(seed=5)
    same.reset(seed=5)
    acts = actions(np.random.default_rng(0), N, 31)
    for a in acts[:30]:
        o_n, r_n, te_n, tr_n, _ = nxt.step(a)
        o_s, r_s, te_s, tr_s, info_s = same.step(a)
        np.testing.assert_array_equal(r_n, r_s)
    assert tr_s.all() and info_s["_final_obs"].all()
    np.testing.assert_array_equal(np.stack(info_s["final_obs"]), o_n)  # the last obs of the episode
    o_n, *_ = nxt.step(acts[30])  # next-step mode resets now
    np.testing.assert_array_equal(o_s, o_n)
    fin = info_s["final_info"]
    assert fin["_cost"].all() and not any(k.startswith("__") for k in fin)
    np.testing.assert_allclose(fin["t"], 3.0)  # the last step of a 30-step episode, not the reset
    assert set(fin) == set(info_s) - {"final_obs", "_final_obs", "final_info", "_final_info"}


@pytest.mark.parametrize("filt", ["dopcbf", None])
def test_lean_info_is_the_full_info_restricted_to_its_keys(filt):
    """``info="lean"`` (what the SB3 adapter reads) has exactly its keys, with the full info's values, masks
    and types, on every step: the reset, plain steps and the steps whose episodes end (``final_info``)."""
    envs = {
        mode: batched_vec(N, filt, "closed_form", 25, autoreset_mode="SameStep", info=mode) for mode in ("full", "lean")
    }
    top = ["cost", "h_true", "jerk", "collision"] + ([] if filt is None else ["safety_filter"])

    def same(lean, full, keys):
        assert sorted(lean) == sorted(keys + [f"_{k}" for k in keys if f"_{k}" in full])
        for k in lean:
            if k == "safety_filter":
                same(lean[k], full[k], ["intervened"])
            else:
                assert type(lean[k]) is type(full[k]) and lean[k].dtype == full[k].dtype, k
                np.testing.assert_array_equal(lean[k], full[k], err_msg=k)

    out = {m: e.reset(seed=3) for m, e in envs.items()}
    same(out["lean"][1], out["full"][1], top)
    ended = 0
    for a in actions(np.random.default_rng(1), N, 60):
        out = {m: e.step(a) for m, e in envs.items()}
        lean, full = out["lean"][4], out["full"][4]
        same({k: v for k, v in lean.items() if "final" not in k}, {k: full[k] for k in full if k in lean}, top)
        if "final_info" in full:
            ended += 1
            same(lean["final_info"], full["final_info"], top)
            np.testing.assert_array_equal(lean["_final_info"], full["_final_info"])
    assert ended >= 2  # episodes of 25 steps (and the collisions of the full-throttle bursts) ended


def test_reset_mask_resets_only_the_masked_sub_envs():
    vec = GradedACCVectorEnv(3, layer="dopcbf", env_preset="paper")
    vec.reset(seed=0)
    for _ in range(5):
        vec.step(np.full((3, 1), 0.5, dtype=np.float32))
    before = vec.engine.D.copy()
    obs, info = vec.reset(options={"reset_mask": np.array([False, True, False])})
    assert info["_t"].tolist() == [False, True, False]

    def masks(d, at=""):  # every `_key` mask, nested ones too, by its path
        for k, v in d.items():
            if isinstance(v, dict):
                yield from masks(v, f"{at}{k}.")
            elif k.startswith("_"):
                yield f"{at}{k}", v

    found = dict(masks(info))
    assert {"_t", "_safety_filter", "safety_filter._intervened", "reward_terms._jerk"} <= set(found)
    assert all(m.tolist() == [False, True, False] for m in found.values()), found
    assert {k.removeprefix("_") for k in info if k.startswith("_")} == {k for k in info if not k.startswith("_")}
    assert vec.engine.D[1] == 70.0 and vec.engine.t[1] == 0.0
    np.testing.assert_array_equal(vec.engine.D[[0, 2]], before[[0, 2]])
    assert vec.engine.d_hat[1] == 0.0


def test_disabled_autoreset_requires_a_manual_reset():
    vec = GradedACCVectorEnv(2, max_episode_steps=3, autoreset_mode="Disabled")
    vec.reset(seed=0)
    for _ in range(3):
        *_, tr, _ = vec.step(np.zeros((2, 1), dtype=np.float32))
    assert tr.all()
    with pytest.raises(RuntimeError, match="reset_mask"):
        vec.step(np.zeros((2, 1), dtype=np.float32))
    first, _ = vec.reset(options={"reset_mask": np.array([True, False])})
    with pytest.raises(RuntimeError, match="reset_mask"):  # row 1 is still done
        vec.step(np.zeros((2, 1), dtype=np.float32))
    obs, _ = vec.reset(options={"reset_mask": np.array([False, True])})
    np.testing.assert_array_equal(obs[0], first[0])  # a masked-out row keeps its state
    # both rows run a fresh episode: its step counter restarted, so it truncates after 3 steps again
    truncs = []
    for _ in range(3):
        obs, _, te, tr, _ = vec.step(np.zeros((2, 1), dtype=np.float32))
        assert not te.any() and np.isfinite(obs).all()
        truncs.append(tr.copy())
    assert not truncs[0].any() and not truncs[1].any() and truncs[2].all()


def test_bad_input_is_rejected_early():
    with pytest.raises(ValueError, match="layer"):
        GradedACCVectorEnv(2, layer="dop")
    with pytest.raises(ValueError, match="solver"):
        GradedACCVectorEnv(2, layer="dopcbf", solver="gurobi")
    with pytest.raises(ValueError, match="initial_gapp"):
        GradedACCVectorEnv(2, initial_gapp=3.0)
    with pytest.raises(ValueError, match="autoreset_mode"):
        GradedACCVectorEnv(2, autoreset_mode="later")
    with pytest.raises(TypeError):
        GradedACCVectorEnv(0.5)
    vec = GradedACCVectorEnv(2)
    with pytest.raises(RuntimeError, match="before reset"):
        vec.step(np.zeros((2, 1)))
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((3, 1)))
    with pytest.raises(ValueError, match="finite"):
        vec.step(np.array([[0.0], [np.nan]]))


def test_road_batch_equals_each_road_everywhere():
    rng = np.random.default_rng(0)
    roads = [random_road(rng) for _ in range(5)]
    batch = RoadBatch(roads)
    knots = roads[0].s_knots
    pts = np.concatenate([[-5.0, 0.0], knots, knots + 1e-9, knots - 1e-9, rng.uniform(-10, 4100, 200), [5000.0]])
    for s in pts:
        got = batch.grade(np.full(5, s))
        want = np.array([r.grade(float(s)) for r in roads])
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)
    new = random_road(rng)
    batch.replace(2, new)
    s = rng.uniform(0, 4000, 5)
    assert batch.grade(s)[2] == pytest.approx(new.grade(float(s[2])), abs=1e-15)
    lin = KnotRoad(knots, new.theta_knots, interpolation="linear")
    batch.replace(1, lin)  # a different interpolation leaves the fast path, still exact
    assert batch.grade(s)[1] == pytest.approx(lin.grade(float(s[1])), abs=1e-15)


def test_determinism_and_returned_data_not_reused():
    """Gymnasium's env-checker properties that apply to a vector env (check_reset_seed_determinism,
    check_step_determinism, check_returned_data_not_reused): reset/step determinism
    under a seed, and data handed out is never modified by later steps or resets."""
    import copy

    def run(env):
        out = [env.reset(seed=9)]
        for a in actions(np.random.default_rng(1), N, 120):
            out.append(env.step(a))
        return out

    a = batched_vec(N, "dopcbf", "closed_form", 40)
    b = batched_vec(N, "dopcbf", "closed_form", 40)
    ra = run(a)
    rb = run(b)
    np.testing.assert_equal(ra, rb)  # exact, NaN == NaN, recursing into the info dicts
    # keep a deep copy of what one step returned, then step/reset more: nothing may change
    held = a.step(actions(np.random.default_rng(2), N, 1)[0])
    snapshot = copy.deepcopy(held)
    for act in actions(np.random.default_rng(3), N, 60):
        a.step(act)
    a.reset(options={"reset_mask": np.array([True, False, True, False])})
    np.testing.assert_equal(held, snapshot)


def test_reset_options_reach_every_sub_env():
    vec = GradedACCVectorEnv(3, layer="dopcbf")
    obs, info = vec.reset(seed=0, options={"road": "flat", "initial_gap": 50.0, "leader_speed": 15.0})
    np.testing.assert_array_equal(obs[:, 0], 50.0)
    np.testing.assert_array_equal(info["v_lead"], 15.0)
    np.testing.assert_array_equal(info["theta"], 0.0)
    with pytest.raises(ValueError, match="unknown reset option"):
        vec.reset(options={"gap": 1.0})


def test_intervention_penalty_matches_the_wrapper():
    def make():
        env = gym.make(ENV_ID, max_episode_steps=1000)
        return SafetyFilter(env, layer="dopcbf", solver="closed_form", intervention_penalty=0.3, fused=False)

    ref = SyncVectorEnv([make for _ in range(N)])
    vec = batched_vec(N, "dopcbf", "closed_form", 1000, intervention_penalty=0.3)
    plain = batched_vec(N, "dopcbf", "closed_form", 1000)
    for e in (ref, vec, plain):
        e.reset(seed=2)
    penalised = 0
    for a in actions(np.random.default_rng(2), N, 150):
        _, r_r, *_ = ref.step(a)
        _, r_v, *_, info = vec.step(a)
        _, r_p, *_ = plain.step(a)
        np.testing.assert_allclose(r_v, r_r, rtol=0, atol=1e-9)
        penalised += int((r_v < r_p - 1e-12).sum())
        assert not (r_v > r_p + 1e-12).any()  # a penalty never pays
    assert penalised > 0
