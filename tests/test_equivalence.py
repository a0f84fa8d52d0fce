"""The ACC's derived filter equals the hand-written one it replaced, trajectory for trajectory.

The oracle (tests/acc_oracle.py: the old barrier rows, observer and envelope monitor, as they were)
runs beside the same plant (the batched engine without a filter) in the wrapper's order: decision,
plant, observer, monitor. The derived filter runs in the batched engine. Both drive the stress
suite's adversarial agents (each with its own, identically seeded random stream) on the same roads,
leaders and starts; every applied input, ``h``, ``iota`` and ``d_hat`` must agree to 1e-9 at every
step of every row.
"""

from __future__ import annotations

import math
from dataclasses import replace

import acc_oracle as O
import numpy as np
import pytest

from dopcbf_gym.envs.acc_config import GradedACCConfig
from dopcbf_gym.envs.leaders import draw_plan
from dopcbf_gym.interface import piecewise_accel_to_action, piecewise_action_to_accel
from dopcbf_gym.model import ACCModel, VehicleParams
from dopcbf_gym.qp import project_1d
from dopcbf_gym.roads import random_road
from dopcbf_gym.stress import AGENTS, StressAgent, initial_states, leader_config, make_road
from dopcbf_gym.systems.acc import DesignEnvelope, preset_gains
from dopcbf_gym.vector.engine import BatchedACC

TOL = 1e-9


def _oracle_constants(params: VehicleParams, gains, env: DesignEnvelope, dt: float) -> dict[str, float]:
    g = params.g
    return {
        "T": params.reaction_time,
        "mu_g": params.mu * g,
        "d_max": g * math.sin(env.theta_max),
        "drag": params.drag / params.mass,
        "alpha": gains.alpha,
        "sigma": gains.sigma,
        "nu": gains.nu,
        "alpha_d": gains.alpha_d,
        "omega": gains.omega,
        "g_kappa": g * gains.kappa_max,
        "l": gains.observer_gain,
        "l_d": O.discrete_gain(gains.observer_gain, dt),
        "rho": math.exp(-gains.observer_gain * dt),
        "env_g_kappa": g * env.kappa_max,
        "v_min": env.v_min,
        "v_max": env.v_max,
    }


def _compare(config, roads, plans, D0, v0, vl0, agents, steps, layer, gain_preset, fallback, plant_params=None):
    """Run the derived filter (engine) and the oracle (beside an unfiltered engine) in lockstep; return the
    largest difference of (u applied, h, iota, d_hat) and how often the filter intervened."""
    n = len(roads)
    env = DesignEnvelope()
    nominal = config.params
    plant_cfg = config if plant_params is None else replace(config, params=plant_params)
    gains = preset_gains(gain_preset, env)
    new = BatchedACC(n, plant_cfg, {"layer": layer, "gains": gains, "fallback": fallback, "model": nominal})
    plant = BatchedACC(n, plant_cfg)  # the same plant, leader and reward, no filter
    for eng in (new, plant):
        eng.set_rows(np.arange(n), D0, v0, vl0, roads, plans)
    c = _oracle_constants(nominal, gains, env, config.dt)
    kinds = O.KIND_CODES
    kind = kinds["dopcbf" if layer == "none" else layer]
    fb_kind = -1 if fallback is None else kinds[fallback]
    consts = (
        c["T"],
        c["mu_g"],
        c["d_max"],
        c["drag"],
        c["alpha"],
        c["sigma"],
        c["nu"],
        c["alpha_d"],
        c["omega"],
        c["g_kappa"],
        c["l"],
    )
    d_hat = np.zeros(n)
    z = -c["l_d"] * v0
    eb = np.full(n, 2.0 * c["d_max"])
    mon = O.MonitorState(np.full(n, np.nan), np.zeros(n), np.full(n, np.nan))
    road_ok = np.array([not env.road_violations(*r.bounds()) for r in roads])
    hold = road_ok & (v0 >= env.v_min) & (v0 <= env.v_max)
    u_min, u_max = float(nominal.u_min), float(nominal.u_max)
    worst = dict.fromkeys(("u", "h", "iota", "d_hat", "state"), 0.0)
    interventions = 0
    for _ in range(steps):
        a_new = np.clip(np.concatenate([ag(new.observation()[s]) for s, ag in agents[0]]), -1.0, 1.0)
        a_old = np.clip(np.concatenate([ag(plant.observation()[s]) for s, ag in agents[1]]), -1.0, 1.0)
        # the oracle's decision at the plant's state, in the wrapper's order
        u_ref = piecewise_action_to_accel(a_old, u_min, u_max)
        t, fb = O.filter_terms(kind, fb_kind, hold, plant.D, plant.v, plant.v_lead, d_hat, *consts)
        u_p, ok = project_1d(u_ref, t.a, t.b, u_min, u_max)
        u = u_p if layer != "none" else np.where(fb, u_p, u_ref)
        intervened = np.abs(u - u_ref) > 1e-6
        own = O.barrier_row(kind, plant.D, plant.v, plant.v_lead, d_hat, *consts)  # the layer's own row
        applied = np.where(intervened, piecewise_accel_to_action(u, u_min, u_max), a_old)
        v_prev = plant.v
        plant.step(applied)
        res = new.step(a_new)
        v_new = plant.v
        z, d_hat, eb = O.observer_advance(
            z, eb, v_prev, v_new, u, config.dt, c["drag"], c["l"], c["l_d"], c["omega"], c["g_kappa"]
        )
        mon, flags = O.monitor_update(
            mon, v_prev, v_new, u, config.dt, c["drag"], c["rho"], c["d_max"], c["env_g_kappa"], c["v_min"], c["v_max"]
        )
        hold = flags.hold & road_ok
        for key, x, y in (
            ("u", res.u_filter, u),
            ("h", res.h, own.h),
            ("iota", res.iota, own.iota),
            ("d_hat", new.d_hat, d_hat),
            ("state", new.D, plant.D),
        ):
            worst[key] = max(worst[key], float(np.max(np.abs(x - y) / (1.0 + np.abs(y)))))
        assert np.array_equal(res.assumptions_hold, hold)
        assert np.array_equal(res.fallback_active, fb)
        interventions += int(intervened.sum())
    return worst, interventions


def _agents(n_per: int, dt: float, seed: int):
    """The stress suite's four agents, twice (the derived run and the oracle's), on the same random streams."""
    out = []
    for _ in range(2):
        rng = np.random.default_rng(seed)
        out.append(
            [(slice(i * n_per, (i + 1) * n_per), StressAgent(kind, n_per, dt, rng)) for i, kind in enumerate(AGENTS)]
        )
    return out


def _random_roads_problem(n_roads: int, seed: int = 0):
    cfg = GradedACCConfig.for_preset("acc")  # the mixed leader: constant, braking events, HWFET
    rng = np.random.default_rng(seed)
    roads = [random_road(np.random.default_rng([seed, j])) for j in range(n_roads)] * len(AGENTS)
    plans = [draw_plan(cfg.leader, rng) for _ in roads]
    vl0 = np.array([p.speed0 for p in plans])
    D0, v0 = initial_states(rng, vl0, ACCModel(cfg.params), 5.0)
    return cfg, roads, plans, D0, v0, vl0


@pytest.mark.parametrize(("layer", "fallback"), [("dopcbf", None), ("dopcbf", "robust"), ("docbf", None)])
def test_derived_acc_filter_equals_the_hand_written_one_on_random_roads(layer, fallback):
    n_roads, steps = 250, 400
    cfg, roads, plans, D0, v0, vl0 = _random_roads_problem(n_roads)
    worst, interventions = _compare(
        cfg, roads, plans, D0, v0, vl0, _agents(n_roads, cfg.dt, 1), steps, layer, "certified", fallback
    )
    assert all(v < TOL for v in worst.values()), worst
    assert interventions > 0.1 * n_roads * len(AGENTS) * steps  # the filter really acted


@pytest.mark.parametrize("leader", ["braking", "stop_and_go"])
def test_derived_acc_filter_equals_the_hand_written_one_on_the_stress_roads_with_a_mismatched_plant(leader):
    """The stress suite's roads (inside and outside the envelope), a heavy plant, the fallback acting."""
    env = DesignEnvelope()
    nominal = VehicleParams()
    heavy = replace(nominal, mass=nominal.mass * 1.1, drag=nominal.drag * 0.8)
    cfg = GradedACCConfig.for_preset("acc", params=nominal, leader=leader_config(leader))
    rng = np.random.default_rng(5)
    per = 40
    families = ("ramp", "crest", "ramp_steep", "step")
    roads = [make_road(families[j % 4], rng, env, 2800.0) for j in range(per)] * len(AGENTS)
    plans = [draw_plan(cfg.leader, rng) for _ in roads]
    vl0 = np.array([p.speed0 for p in plans])
    D0, v0 = initial_states(rng, vl0, ACCModel(nominal), 5.0)
    worst, interventions = _compare(
        cfg,
        roads,
        plans,
        D0,
        v0,
        vl0,
        _agents(per, cfg.dt, 2),
        600,
        "dopcbf",
        "certified",
        "robust",
        plant_params=heavy,
    )
    assert all(v < TOL for v in worst.values()), worst
    assert interventions > 0


@pytest.mark.slow
def test_derived_acc_filter_equals_the_hand_written_one_on_1000_random_roads():
    """The issue's measure: 1,000 random roads x the four adversarial agents, 100 s each (prints the worst)."""
    cfg, roads, plans, D0, v0, vl0 = _random_roads_problem(1000, seed=3)
    worst, interventions = _compare(
        cfg, roads, plans, D0, v0, vl0, _agents(1000, cfg.dt, 4), 1000, "dopcbf", "certified", "robust"
    )
    print("worst relative differences:", worst, "interventions:", interventions)
    assert all(v < TOL for v in worst.values()), worst
