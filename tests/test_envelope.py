"""The design envelope, the certified default gains, the assumption monitor and the fallback."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from dopcbf_gym.envs.acc_config import GradedACCConfig
from dopcbf_gym.envs.graded_acc import GradedACCEnv
from dopcbf_gym.filter import EnvelopeWarning
from dopcbf_gym.roads import ConstantGrade, KnotRoad, RoadBatch, random_road, three_section_road
from dopcbf_gym.stress import ROAD_FAMILIES, StressAgent, StressConfig, make_road, run_job, run_stress
from dopcbf_gym.systems.acc import (
    KAPPA_MAX_SHIPPED_ROADS,
    CBFGains,
    DesignEnvelope,
    certifies,
    preset_gains,
    resolve_gains,
)
from dopcbf_gym.vector.engine import BatchedACC
from dopcbf_gym.wrappers import SafetyFilter

ENV = DesignEnvelope()


# --- the envelope and the presets ----------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"kappa_max": -1e-3}, "kappa_max"),
        ({"kappa_max": math.nan}, "kappa_max"),
        ({"theta_max": 0.0}, "theta_max"),
        ({"theta_max": 2.0}, "theta_max"),
        ({"v_min": 30.0, "v_max": 20.0}, "v_min < v_max"),
        ({"v_max": -1.0}, "v_max"),
    ],
)
def test_bad_envelopes_are_rejected_naming_the_value(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DesignEnvelope(**kwargs)


def test_a_theta_max_beyond_the_tyres_grip_and_a_fallback_naming_no_layer_are_rejected():
    with pytest.raises(ValueError, match="tyres cannot hold"):
        SafetyFilter(GradedACCEnv(road="flat"), envelope={"theta_max": 1.0})
    with pytest.raises(ValueError, match="fallback"):
        SafetyFilter(GradedACCEnv(road="flat"), fallback="dopcfb")
    with pytest.raises(ValueError, match="gain preset"):
        SafetyFilter(GradedACCEnv(road="flat"), gains="papr")


def test_default_gains_are_certified_for_every_shipped_road_generator():
    assert CBFGains().kappa_max == KAPPA_MAX_SHIPPED_ROADS
    assert not ENV.road_violations(*three_section_road().bounds())  # 0.0045 rad/m (up to round-off)
    rng = np.random.default_rng(0)
    assert max(random_road(rng).max_grade_rate for _ in range(50)) <= KAPPA_MAX_SHIPPED_ROADS
    f = SafetyFilter(GradedACCEnv(road="flat"))
    gains = f.filter.setup.extra["cbf_gains"]
    assert f.certified and gains.kappa_max == f.filter.setup.envelope.kappa_max and gains.omega == 0.0


def test_presets_bounds_and_which_certify():
    cert, const, paper = (preset_gains(n, ENV) for n in ("certified", "certified_constant", "paper"))
    assert certifies(cert, ENV) and certifies(const, ENV) and not certifies(paper, ENV)
    assert const.omega == pytest.approx(9.81 * ENV.kappa_max * ENV.v_max)
    # the state-dependent bound is the tighter one at every speed below v_max, equal at v_max
    for v in (0.0, 10.0, 25.0):
        assert cert.omega_at(v) < const.omega_at(v)
    assert cert.omega_at(ENV.v_max) == pytest.approx(const.omega_at(ENV.v_max))
    # a dict sets some fields; the rest are the certified defaults for the envelope
    g = resolve_gains({"sigma": 2.0}, ENV.replace(kappa_max=0.01))
    assert g.sigma == 2.0 and g.kappa_max == 0.01
    assert resolve_gains(None, ENV.replace(kappa_max=0.01)).kappa_max == 0.01


def test_uncertified_gains_warn_and_say_so_in_info_while_the_default_is_silent():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        SafetyFilter(GradedACCEnv(road="flat"))
    with pytest.warns(EnvelopeWarning, match="do not cover"):
        f = SafetyFilter(GradedACCEnv(road="flat"), gains="paper")
    _, info = f.reset(seed=0)
    assert info["safety_filter"]["certified"] is False


def test_the_envelopes_theta_max_is_the_grade_the_barriers_plan_for():
    f = SafetyFilter(GradedACCEnv(road="flat"), envelope={"theta_max": 0.1})
    assert f.filter.setup.values["theta_max"] == 0.1
    # the robust layer's safe distance plans for the decline -theta_max: a smaller envelope, a larger h
    r1 = SafetyFilter(GradedACCEnv(road="flat"), layer="robust", envelope={"theta_max": 0.1})
    r2 = SafetyFilter(GradedACCEnv(road="flat"), layer="robust")
    x = [80.0, 20.0, 20.0]
    assert r1.filter.rows("robust", x, [0.0])[0]["h"] > r2.filter.rows("robust", x, [0.0])[0]["h"]


# --- the theorem, numerically ---------------------------------------------------------------
@pytest.mark.parametrize("family", ["ramp", "sine", "crest"])
def test_h_minus_sigma_ve_stays_nonnegative_on_roads_at_the_envelopes_rate(family):
    """With omega(v) = g kappa_max v, h(x, d_hat) - sigma e^2 / 2 >= 0 along trajectories driven by
    adversarial agents on roads whose grade changes at exactly kappa_max (e = d - d_hat, true d)."""
    rng = np.random.default_rng(11)
    worst = math.inf
    for ep, agent in enumerate(("full_throttle", "bang_bang", "random", "tailgater")):
        road = make_road(family, rng, ENV, 3000.0)
        f = SafetyFilter(GradedACCEnv(leader="braking", road=road), solver="closed_form")
        obs, _ = f.reset(seed=ep)
        act = StressAgent(agent, 1, 0.1, rng)
        it, sig = f.unwrapped, f.filter.gains.sigma
        for _ in range(600):
            obs, _, term, trunc, info = f.step(np.array([act(obs[None])[0]], dtype=np.float32))
            d_true = -9.81 * math.sin(it.road.grade(it.s))
            e = d_true - f.d_hat[0]
            worst = min(worst, f.filter.rows("dopcbf", it.safety_state(), f.d_hat)[0]["h"] - 0.5 * sig * e * e)
            assert info["safety_filter"]["assumptions_hold"]  # inside the envelope: no false alarm
            if term or trunc:
                break
    assert worst >= 0.0


# --- the monitor ---------------------------------------------------------------------------
def _step_road():
    return KnotRoad([0.0, 200.0, 200.2, 5000.0], [0.0, 0.0, -0.15, -0.15], interpolation="linear")


def test_a_road_outside_the_envelope_warns_at_reset_and_is_flagged_throughout():
    f = SafetyFilter(GradedACCEnv(road=_step_road(), leader="constant"), solver="closed_form")
    with pytest.warns(EnvelopeWarning, match="grade rate 0.75 rad/m > kappa_max"):
        _, info = f.reset(seed=0)
    assert info["safety_filter"]["assumptions_hold"] is False
    assert info["safety_filter"]["declared_in_envelope"] is False
    for _ in range(50):
        _, _, _, _, info = f.step(np.zeros(1, np.float32))
        assert info["safety_filter"]["assumptions_hold"] is False


class _Undeclared(GradedACCEnv):
    def disturbance_violations(self, setup):
        return None  # an env that cannot tell its road


def test_the_online_monitor_flags_a_grade_step_within_one_period_and_clears_after_the_observer_catches_up():
    f = SafetyFilter(_Undeclared(road=_step_road(), leader="constant"), solver="closed_form")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        f.reset(seed=0, options={"initial_speed": 20.0, "leader_speed": 20.0, "initial_gap": 100.0})
    hold, s = [], []
    for _ in range(200):
        _, _, _, _, info = f.step(np.zeros(1, np.float32))
        hold.append(info["safety_filter"]["assumptions_hold"])
        s.append(f.unwrapped.s)
    hold, s = np.array(hold), np.array(s)
    crossed = int(np.argmax(s > 200.2))  # the first step that ends past the step in grade
    assert hold[: crossed - 1].all() and not hold[crossed]  # flagged in the period that crosses it
    cleared = crossed + int(np.argmax(hold[crossed:]))
    assert 0.5 < 0.1 * (cleared - crossed) < 3.0  # about ln(excess / tol) / l seconds later
    assert hold[cleared:].all()


# --- the batched engine: the same monitor and fallback as the wrapper ----------------------
def test_batched_engine_matches_the_wrapper_with_a_fallback_on_a_road_outside_the_envelope():
    road = _step_road()
    cfg = GradedACCConfig.for_preset("acc", leader="constant", road=road)
    f = SafetyFilter(_Undeclared(config=cfg), solver="closed_form", fallback="robust")  # online flags only
    f.reset(seed=0, options={"initial_speed": 20.0, "leader_speed": 20.0, "initial_gap": 150.0})
    eng = BatchedACC(1, cfg, layer="dopcbf", fallback="robust", declared_roads=False)
    eng.set_rows(np.arange(1), np.array([150.0]), np.array([20.0]), np.array([20.0]), [road])
    used_fallback = False
    for k in range(150):
        a = np.array([1.0 if (k // 5) % 2 == 0 else -0.3], dtype=np.float32)
        _, _, _, _, info = f.step(a)
        res = eng.step(a.astype(np.float64))
        sf = info["safety_filter"]
        assert bool(res.assumptions_hold[0]) == sf["assumptions_hold"]
        assert bool(res.fallback_active[0]) == (sf["active_layer"] == "robust")
        assert res.u_filter[0] == sf["u_applied"]
        used_fallback |= sf["active_layer"] == "robust"
    assert used_fallback


def test_ragged_road_batches_equal_the_scalar_roads():
    rng = np.random.default_rng(0)
    roads = [make_road(fam, rng, ENV, 3000.0) for fam in ROAD_FAMILIES for _ in range(3)]
    roads += [ConstantGrade(0.1), three_section_road(), random_road(rng)]
    batch = RoadBatch(roads)
    assert batch.compiled  # one knot table for roads of different knots
    for _ in range(20):
        s = rng.uniform(-100.0, 3500.0, len(roads))
        ref = np.array([r.grade(float(x)) for r, x in zip(roads, s, strict=True)])
        np.testing.assert_allclose(batch.grade(s), ref, rtol=0, atol=1e-15)


# --- the stress suite ----------------------------------------------------------------------
def test_stress_default_is_safe_inside_the_envelope_and_flags_before_every_violation_outside(tmp_path):
    cfg = StressConfig(
        episodes=2,
        horizon_s=40.0,
        leaders=("braking", "stop_and_go"),
        mismatches=("heavy",),
        settings=("default", "no_fallback", "undeclared", "paper"),
    )
    seen = []
    rows = run_stress(cfg, tmp_path, progress=seen.append)
    inside = [r for r in rows if r["inside"]]
    default = [r for r in rows if r["setting"] == "default"]
    # the default (certified gains, robust fallback) is safe inside and outside the envelope
    assert sum(r["violations"] + r["collisions"] for r in default) == 0
    assert min(r["min_h_true_m"] for r in default) >= 0.0
    # without the fallback it is safe inside; outside it can fail, but never without a flag first
    alone = [r for r in rows if r["setting"] == "no_fallback"]
    assert sum(r["violations"] + r["collisions"] for r in alone if r["inside"]) == 0
    assert sum(r["violations"] for r in alone if not r["inside"]) > 0
    assert sum(r["unflagged_violations"] for r in alone) == 0
    # the paper's omega = 0 is not enough even inside the envelope (and the monitor cannot see that)
    assert sum(r["violations"] for r in inside if r["setting"] == "paper") > 0
    # resumes from the saved jobs with the same cells
    again = run_stress(cfg, tmp_path, progress=seen.append)
    assert again == rows and sum("cached" in m for m in seen) == len(cfg.jobs())


def test_a_resumed_stress_run_writes_every_file_byte_for_byte_as_a_fresh_one(tmp_path, monkeypatch, capsys):
    import dopcbf_gym.stress as stress
    from dopcbf_gym.cli import main

    argv = [
        "stress",
        "--episodes",
        "1",
        "--horizon",
        "2",
        "--families",
        "ramp",
        "step",
        "--agents",
        "full_throttle",
        "--leaders",
        "constant",
        "braking",
        "--mismatches",
        "none",
        "--settings",
        "default",
        "paper",
    ]
    assert main([*argv, "--out", str(tmp_path / "fresh")]) == 0
    run_job, calls = stress.run_job, []

    def interrupted(*args, **kwargs):  # Ctrl-C in the third of four jobs
        calls.append(args)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return run_job(*args, **kwargs)

    monkeypatch.setattr(stress, "run_job", interrupted)
    assert main([*argv, "--out", str(tmp_path / "resumed")]) == 130
    monkeypatch.setattr(stress, "run_job", run_job)
    assert main([*argv, "--out", str(tmp_path / "resumed")]) == 0
    assert "cached" in capsys.readouterr().err  # the first two jobs were not run again

    def files(d):
        return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}

    fresh, resumed = files(tmp_path / "fresh"), files(tmp_path / "resumed")
    assert fresh.keys() == resumed.keys() and {"cells.csv", "report.md"} <= fresh.keys()
    for name in fresh:
        assert resumed[name] == fresh[name], name
    assert fresh["cells.csv"].decode().splitlines()[0] == ",".join(stress.CELL_COLUMNS)
    assert b"wall time" not in fresh["report.md"]  # the report depends on the cells only, not on how long it took


def test_stress_config_rejects_unknown_names():
    with pytest.raises(ValueError, match="agent"):
        StressConfig(agents=("tailgator",))
    with pytest.raises(ValueError, match="episodes"):
        StressConfig(episodes=0)


def test_stress_roads_have_the_rates_their_family_promises():
    rng = np.random.default_rng(1)
    for fam in ROAD_FAMILIES:
        for _ in range(5):
            r = make_road(fam, rng, ENV, 2000.0)
            lo, hi, rate = r.bounds()
            assert max(-lo, hi) <= ENV.theta_max
            inside = not ENV.road_violations(lo, hi, rate)
            assert inside == (fam in ("ramp", "sine", "crest")), (fam, rate)


def test_stress_job_is_deterministic():
    cfg = StressConfig(episodes=1, horizon_s=10.0, families=("step",), agents=("random",), leaders=("braking",))
    a = run_job(cfg, "default", "braking", "none", 3)
    b = run_job(cfg, "default", "braking", "none", 3)
    assert a == b


@pytest.mark.slow
def test_full_stress_suite_meets_its_targets(tmp_path):
    """The default `dopcbf stress` grid: the default (certified gains, robust fallback) has no
    violation or collision anywhere, inside or outside the envelope; without the fallback there is
    none inside and every violation outside is flagged first."""
    rows = run_stress(StressConfig(), tmp_path)
    default = [r for r in rows if r["setting"] == "default"]
    assert sum(r["violations"] + r["collisions"] for r in default) == 0
    alone = [r for r in rows if r["setting"] in ("no_fallback", "undeclared")]
    assert sum(r["violations"] + r["collisions"] for r in alone if r["inside"]) == 0
    assert sum(r["unflagged_violations"] for r in rows if r["setting"] == "no_fallback") == 0
    assert sum(r["episodes"] for r in rows) >= 10_000
