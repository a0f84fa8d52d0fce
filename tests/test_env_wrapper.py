"""Env and wrapper: API checkers, info, bad input, registration, rendering."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import dopcbf_gym  # noqa: F401  (registers the envs)
from dopcbf_gym.envs import GradedACCEnv
from dopcbf_gym.model import ACCModel, VehicleParams
from dopcbf_gym.wrappers import LAYERS, SafetyFilter


def _no_warnings(fn, *args, **kwargs):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        fn(*args, **kwargs)
    assert [str(x.message) for x in w] == []


@pytest.mark.parametrize("env_id", ["dopcbf_gym/GradedACC-v0", "dopcbf_gym/GradedACCShielded-v0"])
def test_checkers_pass_without_warnings(env_id):
    _no_warnings(check_env, gym.make(env_id).unwrapped)
    _no_warnings(check_env, gym.make(env_id, render_mode="rgb_array").unwrapped)
    _no_warnings(sb3_check_env, gym.make(env_id).unwrapped, warn=True)


@pytest.mark.parametrize("layer", LAYERS)
def test_wrapper_passes_checkers_for_every_layer(layer):
    _no_warnings(sb3_check_env, SafetyFilter(GradedACCEnv(), layer=layer), warn=True)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        check_env(SafetyFilter(gym.make("dopcbf_gym/GradedACC-v0"), layer=layer))
        check_env(SafetyFilter(gym.make("dopcbf_gym/GradedACCPaper-v0", render_mode="rgb_array"), layer=layer))
    # the only message is Gymnasium's notice that it was handed a wrapper
    assert all("different from the unwrapped version" in str(x.message) for x in w)


def test_a_filtered_env_is_rebuilt_from_its_spec():
    f = SafetyFilter(gym.make("dopcbf_gym/GradedACC-v0", road="three_section"), layer="docbf", solver="closed_form")
    g = gym.make(f.spec)
    assert isinstance(g, SafetyFilter) and g.config == f.config
    for env in (f, g):
        env.reset(seed=3)
    for _ in range(50):
        a = np.ones(1, np.float32)
        (o1, r1, *_), (o2, r2, *_) = f.step(a), g.step(a)
        assert np.array_equal(o1, o2) and r1 == r2


def test_action_applied_is_what_the_env_applied():
    env = SafetyFilter(GradedACCEnv(road="flat", initial_gap=500.0), layer="dopcbf")
    env.reset(seed=0)
    for a, applied in ((-5.0, -1.0), (0.25, 0.25), (3.0, 1.0)):
        _, _, _, _, info = env.step(np.array([a]))
        sf = info["safety_filter"]
        assert not sf["intervened"]
        assert sf["action_agent"][0] == a and sf["action_applied"][0] == applied


def test_registration_and_time_limit():
    env = gym.make("dopcbf_gym/GradedACC-v0", road="flat")
    env.reset(seed=0)
    n = 0
    while True:
        _, _, term, trunc, _ = env.step(np.zeros(1, np.float32))
        n += 1
        if term or trunc:
            break
    assert trunc and not term and n == dopcbf_gym.MAX_EPISODE_STEPS


def test_info_contents_and_cost():
    env = GradedACCEnv(road="three_section", initial_gap=40.0)  # starts inside the unsafe set
    _, info = env.reset(seed=0)
    assert info["h_true"] < 0 and info["cost"] == 1.0
    _, r, _, _, info = env.step(np.array([0.5], np.float32))
    for key in ("cost", "h_true", "theta", "d", "D", "v", "v_lead", "s", "t", "u", "jerk", "reward_terms"):
        assert key in info
    assert info["u"] == pytest.approx(0.5 * 0.3 * 9.81)
    terms = info["reward_terms"]
    assert r == pytest.approx(terms["efficiency"] + terms["jerk"] + terms["collision"] + terms["alive"])
    assert info["jerk"] == pytest.approx(info["u"] / 0.1)


def test_collision_terminates_with_penalty():
    env = GradedACCEnv(road="flat", initial_gap=5.0, initial_speed=30.0)
    env.reset(seed=0)
    for _ in range(50):
        _, r, term, _, info = env.step(np.ones(1, np.float32))
        if term:
            break
    assert term and info["collision"] and info["D"] <= 0
    assert info["reward_terms"]["collision"] == -env.config.reward.collision
    with pytest.raises(RuntimeError, match=r"after the episode ended \(it terminated on a collision\); call reset\(\)"):
        env.step(np.zeros(1, np.float32))
    env.reset(seed=1)
    env.step(np.zeros(1, np.float32))  # a new episode steps again


def test_stepping_the_filter_after_its_episode_ended_says_so_not_before_reset():
    crash = SafetyFilter(GradedACCEnv(road="flat", initial_gap=1.0, initial_speed=30.0))  # too close to brake
    with pytest.raises(RuntimeError, match="before reset"):
        crash.step(np.zeros(1))
    crash.reset(seed=0)
    while not crash.step(np.ones(1, np.float32))[2]:
        pass
    with pytest.raises(RuntimeError, match=r"after the episode ended \(it was terminated\); call reset\(\)"):
        crash.step(np.zeros(1))
    short = SafetyFilter(gym.make("dopcbf_gym/GradedACC-v0", max_episode_steps=2))
    short.reset(seed=0)
    assert not short.step(np.zeros(1))[3] and short.step(np.zeros(1))[3]
    with pytest.raises(RuntimeError, match=r"after the episode ended \(it was truncated\)"):
        short.step(np.zeros(1))
    short.reset(seed=0)
    short.step(np.zeros(1))


def test_action_mapping_and_clipping():
    env = GradedACCEnv()
    p = env.model.params
    assert env.action_to_input(np.array([-1.0]))[0] == pytest.approx(p.u_min)
    assert env.action_to_input(np.array([0.0]))[0] == 0.0
    assert env.action_to_input(np.array([1.0]))[0] == pytest.approx(p.u_max)
    assert env.action_to_input(np.array([3.0]))[0] == pytest.approx(p.u_max)  # clipped
    for u in (-7.0, -0.3, 0.0, 1.1, 2.9):
        assert env.action_to_input(env.input_to_action([u]))[0] == pytest.approx(u)


@pytest.mark.parametrize(
    "action, err",
    [
        (np.array([np.nan]), "finite"),
        (np.array([np.inf]), "finite"),
        (np.array([0.1, 0.2]), "shape"),
        (np.zeros((1, 1)), "shape"),
    ],
)
def test_bad_actions_raise(action, err):
    for env in (GradedACCEnv(), SafetyFilter(GradedACCEnv())):
        env.reset(seed=0)
        with pytest.raises(ValueError, match=err):
            env.step(action)


@pytest.mark.parametrize(
    "kwargs, err",
    [
        ({"dt": 0.0}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"substeps": 0}, "substeps"),
        ({"initial_gap": -1.0}, "initial_gap"),
        ({"v_reff": 25.0}, "v_reff"),  # misspelt key
        ({"params": {"mass": -5}}, "mass"),
        ({"params": {"masss": 1}}, "masss"),
        ({"reward": {"speed_scale": 0}}, "speed_scale"),
        ({"leader": {"kind": "teleport"}}, "leader.kind"),
        ({"road": {"kind": "constant", "theta": -1.2}}, "tyres cannot hold"),
        ({"road": 3.0}, "road"),
    ],
)
def test_bad_config_raises_naming_the_value(kwargs, err):
    with pytest.raises((ValueError, TypeError), match=err):
        GradedACCEnv(**kwargs)


def test_bad_wrapper_arguments():
    with pytest.raises(ValueError, match="layer"):
        SafetyFilter(GradedACCEnv(), layer="magic")
    with pytest.raises(ValueError, match="alpha"):
        SafetyFilter(GradedACCEnv(), gains={"alpha": -1})
    with pytest.raises(ValueError, match="sigmaa"):
        SafetyFilter(GradedACCEnv(), gains={"sigmaa": 1})
    with pytest.raises(TypeError, match="SafetyInterface"):
        SafetyFilter(gym.make("CartPole-v1"))
    with pytest.raises(RuntimeError, match="before reset"):
        SafetyFilter(GradedACCEnv()).step(np.zeros(1))
    with pytest.raises(ValueError, match="reset option"):
        GradedACCEnv().reset(options={"raod": "flat"})


def test_wrapper_never_modifies_the_callers_action_and_reports():
    env = SafetyFilter(GradedACCEnv(road="three_section", initial_gap=45.0), layer="dopcbf")
    assert env.action_space == GradedACCEnv().action_space
    env.reset(seed=0)
    action = np.array([1.0], dtype=np.float32)
    _, _, _, _, info = env.step(action)
    assert action[0] == 1.0
    sf = info["safety_filter"]
    assert sf["intervened"] and sf["u_applied"] < sf["u_agent"]
    assert sf["action_applied"][0] < 1.0 and sf["action_agent"][0] == 1.0
    assert info["u"] == pytest.approx(sf["u_applied"])
    for key in ("feasible", "h", "d_hat", "theta_hat", "iota", "solve_time", "error_bound", "layer"):
        assert key in sf


def test_none_layer_passes_actions_and_runs_observer():
    env = SafetyFilter(GradedACCEnv(road={"kind": "constant", "theta": 0.1}), layer="none")
    env.reset(seed=0)
    for _ in range(30):
        _, _, _, _, info = env.step(np.array([0.9], np.float32))
    sf = info["safety_filter"]
    assert not sf["intervened"] and sf["u_applied"] == sf["u_agent"] == pytest.approx(0.9 * 0.3 * 9.81)
    assert sf["theta_hat"] == pytest.approx(0.1, abs=1e-3)


def test_timing_is_opt_in():
    env = SafetyFilter(GradedACCEnv(), timing=True)
    env.reset(seed=0)
    sf = env.step(np.zeros(1))[4]["safety_filter"]
    assert sf["solve_time"] > 0
    env = SafetyFilter(GradedACCEnv())
    env.reset(seed=0)
    assert env.step(np.zeros(1))[4]["safety_filter"]["solve_time"] is None


def test_mismatched_filter_model_is_used():
    heavy = ACCModel(VehicleParams(mass=2500.0))
    env = SafetyFilter(GradedACCEnv(), model=heavy)
    assert env.filter.system.values["drag"] == pytest.approx(0.99428 / 2500.0)  # the filter's model
    assert env.iface.safety_system.values["drag"] == pytest.approx(0.99428 / 1650.0)  # the plant's


def test_intervention_penalty_lowers_reward():
    kw = dict(road="three_section", initial_gap=45.0)
    r = []
    for pen in (0.0, 2.0):
        env = SafetyFilter(GradedACCEnv(**kw), intervention_penalty=pen)
        env.reset(seed=0)
        r.append(env.step(np.ones(1))[1])
    assert r[1] < r[0]


def test_render_rgb_array(tmp_path):
    env = gym.make("dopcbf_gym/GradedACCShielded-v0", render_mode="rgb_array", road="three_section")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 0  # something is drawn
    # the frame shows the filter's decision: the same state drawn without it differs
    base = env.unwrapped.filter.env.unwrapped  # the GradedACCEnv inside the shielded env
    env.step(np.ones(1, dtype=np.float32))
    state = base.render_filter_state
    assert state["layer"] == "dopcbf" and isinstance(state["intervened"], bool)
    with_filter = env.render()
    base.render_filter_state = None
    assert not np.array_equal(with_filter, env.render())
    import matplotlib.image as mpimg

    from tests.figures import assert_figure

    mpimg.imsave(tmp_path / "frame.png", with_filter)
    assert_figure(tmp_path / "frame.png", (600, 300))


@pytest.mark.parametrize(
    "options, err",
    [
        ({"initial_speed": 1e300}, "initial_speed"),
        ({"initial_speed": 1e6}, "initial_speed"),
        ({"initial_speed": -0.5}, "initial_speed"),
        ({"initial_gap": 1e300}, "initial_gap"),
        ({"initial_gap": 0.0}, "initial_gap"),
        ({"leader_speed": 1e6}, "leader_speed"),
        ({"initial_speed": float("inf")}, "initial_speed"),
    ],
)
def test_reset_options_outside_the_declared_ranges_raise(options, err):
    for env in (GradedACCEnv(), SafetyFilter(GradedACCEnv())):
        with pytest.raises(ValueError, match=err):
            env.reset(seed=0, options=options)
    with pytest.raises(ValueError, match=err.replace("leader_speed", "leader")):
        GradedACCEnv(**{k: v for k, v in options.items() if k != "leader_speed"} or {"leader": {"speed": 1e6}})


def test_reset_option_road_takes_the_pairs_form_as_the_config_does():
    pairs = [(0, 0), (500, -0.1), (1000, 0.05)]
    env = GradedACCEnv()
    env.reset(seed=0, options={"road": pairs})
    ref = GradedACCEnv(road=pairs)
    ref.reset(seed=0)
    s = np.linspace(0.0, 1200.0, 49)
    assert np.array_equal(env.road.grade(s), ref.road.grade(s))


def test_a_filter_key_given_to_the_plain_env_points_to_the_shielded_id_and_every_key_is_listed():
    from dopcbf_gym.filter import FilterConfig

    with pytest.raises(ValueError) as exc:
        gym.make("dopcbf_gym/GradedACC-v0", layer="docbf")
    msg = str(exc.value)
    assert msg.startswith("unknown GradedACCEnv key(s) 'layer'; 'layer' configures the safety filter")
    assert 'gym.make("dopcbf_gym/GradedACCShielded-v0", layer=...)' in msg and str(list(FilterConfig.keys())) in msg
    for key in ("env_preset", "max_episode_steps", "render_mode", "road", "leader", "config", "v_ref"):
        assert f"'{key}'" in msg.split("valid keys are", 1)[1], key
    with pytest.raises(ValueError, match=r"'raod' \(did you mean 'road'\?\)"):
        GradedACCEnv(raod="flat")
    with pytest.raises(ValueError, match=r"'layr' \(did you mean 'layer'\?\).*the filter's \['layer'"):
        gym.make("dopcbf_gym/GradedACCShielded-v0", layr="docbf")
    with pytest.raises(ValueError, match='gym.make\\("dopcbf_gym/QuadrotorWindShielded-v0", gains=...\\)'):
        gym.make("dopcbf_gym/QuadrotorWind-v0", gains="paper")
    # what the message recommends works, with env keys, env_preset and gym.make's own beside the filter's
    env = gym.make(
        "dopcbf_gym/GradedACCShielded-v0", layer="docbf", road="flat", env_preset="paper", max_episode_steps=5
    )
    assert env.unwrapped.filter.layer == "docbf" and env.spec.max_episode_steps == 5


def _texts(fig) -> list[str]:
    """Every text drawn on a frame's figure."""
    import matplotlib.text

    return [t.get_text() for t in fig.findobj(matplotlib.text.Text) if t.get_text()]


def assert_every_number_is_named(texts: list[str]) -> None:
    """Each number on a frame is the value of a named quantity: after a '=' or an arrow in its text (axis ticks,
    which the axis labels name, aside), and none stands alone in brackets, as the unexplained '(-4.40)' did."""
    import re

    for text in texts:
        if re.fullmatch(r"[-−]?\d+(\.\d+)?", text):  # an axis tick
            continue
        assert not re.search(r"\(\s*[-+]?\d+(\.\d+)?\s*\)", text), f"a bare number in brackets: {text!r}"
        for m in re.finditer(r"[-+]?\d+\.\d+", text):
            assert re.search(r"[=→]", text[: m.start()]), f"{m.group()} is not named in {text!r}"


def test_the_frame_names_every_number_and_marks_interventions_violations_and_collisions():
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from dopcbf_gym.envs.render import frame_figure

    red = np.array([0xC0, 0x39, 0x2B])

    def red_border(frame) -> float:
        return float((np.abs(frame[2].astype(int) - red).sum(axis=1) < 30).mean())

    shielded = SafetyFilter(GradedACCEnv(render_mode="rgb_array", road="three_section", leader="constant"))
    shielded.reset(seed=0)
    assert_every_number_is_named(_texts(frame_figure(shielded.unwrapped)))
    assert any(t.startswith("safety filter dopcbf: no decision yet") for t in _texts(frame_figure(shielded.unwrapped)))
    while not shielded.step(np.ones(1, np.float32))[4]["safety_filter"]["intervened"]:
        pass
    texts = _texts(frame_figure(shielded.unwrapped))
    assert_every_number_is_named(texts)
    state = shielded.unwrapped.render_filter_state
    ua, uf = state["u_agent"], state["u_applied"]
    assert f"filter dopcbf INTERVENED: agent's acceleration u = {ua:+.2f} → applied u = {uf:+.2f} m/s²" in texts
    assert f"the filter's change of the input Δu = {uf - ua:+.2f} m/s²" in texts
    assert red_border(shielded.render()) < 0.1  # an intervention that keeps it safe is no alarm

    crash = GradedACCEnv(render_mode="rgb_array", road="flat", initial_gap=8.0, initial_speed=30.0, leader="constant")
    crash.reset(seed=0)
    while not crash.step(np.ones(1, np.float32))[2]:
        pass
    fig = frame_figure(crash)
    texts = _texts(fig)
    assert_every_number_is_named(texts)
    assert any(t.startswith("COLLISION: gap D = -") for t in texts) and any(t.startswith("VIOLATION") for t in texts)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    boxes = {t.get_text(): t.get_window_extent(canvas.get_renderer()) for t in fig.axes[0].texts}
    assert not boxes["ego"].overlaps(boxes["leader"]), "the ego and leader labels overlap"
    assert boxes["ego"].x1 < boxes["leader"].x0
    assert red_border(crash.render()) > 0.9  # the frame's red border

    calm = GradedACCEnv(render_mode="rgb_array", road="flat", leader="constant")
    calm.reset(seed=0)
    calm.step(np.zeros(1, np.float32))
    texts = _texts(frame_figure(calm))
    assert_every_number_is_named(texts)
    assert any(t.startswith("safe: h_true") for t in texts) and not any(
        "COLLISION" in t or "VIOLATION" in t for t in texts
    )
    assert red_border(calm.render()) < 0.1


@pytest.mark.parametrize(
    "env_id", ["dopcbf_gym/GradedACC-v0", "dopcbf_gym/GradedACCShielded-v0", "dopcbf_gym/QuadrotorWind-v0"]
)
def test_render_mode_human_draws_in_reset_and_step_without_a_wrapper(env_id, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # headless on purpose: no warning
    env = gym.make(env_id, render_mode="human")
    assert "human" in env.metadata["render_modes"]
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        env.reset(seed=0)
        for _ in range(3):
            env.step(env.action_space.sample())
        assert env.render() is None
    assert [str(x.message) for x in w] == []
    base = env.unwrapped.filter.env.unwrapped if hasattr(env.unwrapped, "filter") else env.unwrapped
    window = getattr(base, "_renderer", None) or getattr(base, "_window", None)
    assert window.driver == "dummy" and window.shown == 1 + 3 + 1
    env.close()


def test_render_mode_human_without_a_display_warns_once_and_runs_on(monkeypatch):
    for var in ("SDL_VIDEODRIVER", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    env = gym.make("dopcbf_gym/GradedACC-v0", render_mode="human")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        env.reset(seed=0)
        for _ in range(5):
            env.step(np.zeros(1, np.float32))
    messages = [str(x.message) for x in w if "render_mode='human'" in str(x.message)]
    assert len(messages) == 1 and "SDL_VIDEODRIVER=dummy" in messages[0] and "rgb_array" in messages[0], messages
    env.close()
