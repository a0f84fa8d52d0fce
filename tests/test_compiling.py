"""The background compile (dopcbf_gym._compiling): a first call runs interpreted while another process compiles,
the switch to compiled code changes no float, and a failed background compile falls back to the caller."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from dopcbf_gym import _compiling as C
from dopcbf_gym._jit import compiled
from dopcbf_gym.layers import LAYERS

ROOT = Path(__file__).resolve().parents[1]

_SOURCE = """
def twice_plus(x, y):
    return 2.0 * x + y
"""


def _module(tmp_path: Path, name: str):
    """A module of one function, in a file (what the disk cache keys on), imported by its path (the compile
    process imports it the same way: it is on no import path)."""
    path = tmp_path / f"{name}.py"
    path.write_text(_SOURCE)
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # a cached entry names its module
    spec.loader.exec_module(mod)
    return mod


def test_a_first_call_runs_interpreted_and_the_next_one_after_the_background_compile_is_compiled(tmp_path, monkeypatch):
    monkeypatch.delenv("DOPCBF_JIT", raising=False)
    kernel = compiled(_module(tmp_path, "bg_first").twice_plus)
    started = C._BACKGROUND.processes
    assert kernel.state == "new"
    assert kernel(1.5, 0.25) == 3.25  # interpreted: nothing compiled in this process
    assert kernel.state == "interpreted" and not kernel.signatures
    assert C.wait_for_compiles(timeout=300)
    assert C._BACKGROUND.processes == started + 1
    assert kernel(1.5, 0.25) == 3.25
    assert kernel.state == "compiled"
    # loaded from the cache the other process wrote, not compiled here
    assert sum(kernel.stats.cache_hits.values()) == 1 and sum(kernel.stats.cache_misses.values()) == 0


def test_a_failed_background_compile_warns_and_compiles_in_the_caller(tmp_path, monkeypatch):
    monkeypatch.delenv("DOPCBF_JIT", raising=False)
    monkeypatch.setattr(C, "_compile_elsewhere", lambda jobs, folder: "simulated failure")
    kernel = compiled(_module(tmp_path, "bg_failed").twice_plus)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        assert kernel(1.0, 1.0) == 3.0
        assert C.wait_for_compiles(timeout=60)
    assert any("simulated failure" in str(w.message) for w in seen)
    assert kernel(1.0, 1.0) == 3.0 and kernel.state == "compiled"
    assert sum(kernel.stats.cache_misses.values()) == 1  # compiled here


def test_eager_mode_compiles_in_the_caller(tmp_path, monkeypatch):
    monkeypatch.setenv("DOPCBF_JIT", "eager")
    kernel = compiled(_module(tmp_path, "bg_eager").twice_plus)
    assert kernel(2.0, 1.0) == 5.0 and kernel.state == "compiled"
    monkeypatch.setenv("DOPCBF_JIT", "sometimes")
    with pytest.raises(ValueError, match="DOPCBF_JIT='sometimes'"):
        C.mode()


# the shielded env (fused) and the wrapper's own path for 300 steps of a fixed action sequence; with an empty cache and the background mode, the
# first steps run interpreted and the rest compiled: the trajectory must be the compiled one, bit for bit
_CHILD = r"""
import hashlib, json, sys
import numpy as np, gymnasium as gym, dopcbf_gym
from dopcbf_gym import kernel as K, _compiling as C
from dopcbf_gym.envs.graded_acc import GradedACCEnv
from dopcbf_gym.wrappers import SafetyFilter
fused = gym.make("dopcbf_gym/GradedACCShielded-v0", leader="mixed")  # the filter in the env's kernel step
generic = SafetyFilter(GradedACCEnv(leader="mixed"), fused=False)  # the wrapper's own loops
envs = (fused, generic)
h = hashlib.sha256()
for env in envs:
    h.update(env.reset(seed=4)[0].tobytes())
rows = generic.rows
kernels = (K.step_rows_serial, rows._decide_fn, rows._observe_fn)
actions = np.random.default_rng(0).uniform(-1, 1, size=(300, 1)).astype(np.float32)
states = []
for i, a in enumerate(actions):
    for env in envs:
        obs, r, term, trunc, info = env.step(a)
        h.update(obs.tobytes()); h.update(np.float64(r).tobytes()); h.update(np.float64(info["h_true"]).tobytes())
        if term or trunc:
            obs, _ = env.reset()
    states.append([k.state for k in kernels])
    if i == 150:
        C.wait_for_compiles(timeout=600)  # the rest of the run compiled
print(json.dumps({"hash": h.hexdigest(), "first": states[0], "last": states[-1],
                  "misses": sum(sum(k.stats.cache_misses.values()) for k in kernels)}))
"""


def _run(cache: Path, mode: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "DOPCBF_CACHE_DIR"}
    env.update(PYTHONPATH=str(ROOT), DOPCBF_CACHE_DIR=str(cache), DOPCBF_JIT=mode)
    done = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_run_that_switches_from_interpreted_to_compiled_is_the_compiled_run_bit_for_bit(tmp_path):
    switched = _run(tmp_path / "empty", "background")
    assert switched["first"] == ["interpreted"] * 3  # the first step did not wait for numba
    assert switched["last"] == ["compiled"] * 3 and switched["misses"] == 0  # loaded what the other process made
    eager = _run(tmp_path / "eager", "eager")
    assert eager["first"] == ["compiled"] * 3
    assert switched["hash"] == eager["hash"]


def _interpreted_run(monkeypatch, make, actions, interpreted: bool) -> np.ndarray:
    """Observations, rewards and info floats of ``make()`` stepped by ``actions``, compiled or every kernel
    interpreted (what a background compile runs meanwhile)."""
    if interpreted:
        monkeypatch.setattr(C.Kernel, "__call__", lambda self, *a: C.interpreted(self.dispatcher.py_func, a))
    try:
        env = make()
        env.reset(seed=5)
        out = []
        for a in actions:
            obs, r, term, trunc, info = env.step(a)
            out.append(np.concatenate([np.ravel(obs), np.ravel(r), np.ravel(info.get("h_true", 0.0))]))
            if np.ndim(term) == 0 and (term or trunc):
                obs, _ = env.reset()
        return np.array(out)
    finally:
        monkeypatch.undo()


@pytest.mark.parametrize("layer", LAYERS)
def test_interpreted_kernels_compute_the_compiled_floats(monkeypatch, layer):
    """Every kernel a path runs (the scalar env and wrapper, the vector env with its resets, the quadrotor's
    filter), interpreted and compiled: the same floats, bit for bit (so a switch in mid-run changes nothing)."""
    import gymnasium as gym

    import dopcbf_gym  # noqa: F401

    rng = np.random.default_rng(1)
    cases = {
        "scalar ACC": (
            lambda: gym.make("dopcbf_gym/GradedACCShielded-v0", leader="mixed", layer=layer),
            rng.uniform(-1, 1, (150, 1)).astype(np.float32),
        ),
        "vector ACC": (
            lambda: gym.make_vec(
                "dopcbf_gym/GradedACC-v0",
                num_envs=8,
                leader="braking",
                layer=layer,
                vectorization_mode="vector_entry_point",
                max_episode_steps=40,
            ),
            rng.uniform(-1, 1, (100, 8, 1)).astype(np.float32),
        ),
    }
    if layer != "none":
        cases["quadrotor"] = (
            lambda: gym.make("dopcbf_gym/QuadrotorWindShielded-v0", layer=layer),
            rng.uniform(-1, 1, (100, 2)).astype(np.float32),
        )
    for name, (make, actions) in cases.items():
        compiled_run = _interpreted_run(monkeypatch, make, actions, interpreted=False)
        interpreted_run = _interpreted_run(monkeypatch, make, actions, interpreted=True)
        np.testing.assert_array_equal(interpreted_run, compiled_run, err_msg=f"{name}, layer {layer}")


def test_no_compiled_formula_squares_with_pow():
    """``x ** 2`` is C's pow() in Python and ``x * x`` in numba: 1 double in 1,000 differs in the last bit.
    No module that numba compiles (the formulas and the generated systems) may write one."""
    import ast

    from dopcbf_gym import _jit as J

    pkg = ROOT / "dopcbf_gym"
    files = [pkg / f"{name}.py" for name in J._SOURCES] + sorted((pkg / "systems" / "_generated").glob("*.py"))
    found = []
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.BinOp)
                and isinstance(node.op, ast.Pow)
                and isinstance(node.right, ast.Constant)
                and node.right.value == 2
            ):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not found, "write x * x, not x ** 2: " + ", ".join(found)


def test_the_generated_code_prints_a_square_as_a_product():
    import sympy as sp

    from dopcbf_gym.codegen.printer import Printer
    from dopcbf_gym.derive import derive
    from dopcbf_gym.systems.acc import ACCSystem

    a, b = sp.symbols("a b", real=True)
    printer = Printer(derive(ACCSystem))
    assert printer.code(a / b**2) == "a/(b*b)"
    assert printer.code((a + b) ** 2) == "((a + b)*(a + b))"
    assert printer.code(a**3) == "a**3"


_PARALLEL_CHILD = r"""
import json
from dopcbf_gym import kernel as K
K.warmup(("batched",))
fns = (K.step_rows_serial, K.step_rows_parallel)
print(json.dumps({"misses": sum(sum(k.stats.cache_misses.values()) for k in fns),
                  "hits": sum(sum(k.stats.cache_hits.values()) for k in fns)}))
"""


def test_the_parallel_variant_of_a_kernel_has_its_own_cache_entry(tmp_path):
    """numba keys a cached entry by function and signature: before the parallel variant had files of its own, it
    loaded the entry the serial variant had just saved, so the "parallel" step ran serial code (measured: CPU time
    equal to wall time at 4096 rows, and 2x slower than the same function compiled in memory)."""
    env = {k: v for k, v in os.environ.items() if k != "DOPCBF_CACHE_DIR"}
    env.update(PYTHONPATH=str(ROOT), DOPCBF_CACHE_DIR=str(tmp_path), DOPCBF_JIT="eager")
    runs = []
    for _ in range(2):  # the first compiles both variants and saves them; the second loads them
        done = subprocess.run(
            [sys.executable, "-c", _PARALLEL_CHILD], env=env, capture_output=True, text=True, timeout=900
        )
        assert done.returncode == 0, done.stderr[-3000:]
        runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
    assert runs[0] == {"misses": 2, "hits": 0}  # both compiled (the bug: 1 miss, the parallel one a "hit")
    assert runs[1] == {"misses": 0, "hits": 2}
    assert len(list(tmp_path.rglob("*_step_rows*-parallel.nbi"))) == 1


def test_background_compiles_of_several_processes_compile_a_kernel_once(tmp_path):
    """Two processes' compile workers for the same kernel and one empty cache (a SubprocVecEnv starts one per
    env): they take turns on the folder's lock, so one compiles and the other loads what it saved."""
    import pickle

    from dopcbf_gym import roads

    disp = roads.knot_grade_many.dispatcher
    args = (np.array([0.0, 1.0]), np.zeros(2), True, np.zeros(1), np.zeros(1))
    spec = [(roads.__name__, roads.__file__, "_knot_grade_many", False, tuple(disp.typeof_pyval(a) for a in args))]
    jobs = tmp_path / "jobs"
    jobs.mkdir()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "DOPCBF_CACHE_DIR": str(tmp_path / "cache"), "DOPCBF_JIT": "eager"}
    procs = []
    for k in range(2):
        job = jobs / f"jobs-{k}.pkl"
        job.write_bytes(pickle.dumps(spec))
        cmd = [sys.executable, "-m", "dopcbf_gym._compile_worker", str(job)]
        procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    outs = [p.communicate(timeout=600) for p in procs]
    assert all(p.returncode == 0 for p in procs), [err[-2000:] for _, err in outs]
    done = sorted(json.loads(out.strip().splitlines()[-1])["compiled"] for out, _ in outs)
    assert done == [0, 1], outs  # compiled once, loaded once
    assert not list(jobs.glob("jobs-*.pkl"))  # each worker removed its job file
