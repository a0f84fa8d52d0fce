"""The disk cache of compiled code under faults: damaged entries, a read-only folder, its permissions.

Each case runs in a fresh interpreter, so that the kernels are loaded from the disk (never from
memory). The cache is filled once per module and copied for every case.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import pytest

from dopcbf_gym import _jit as J

ROOT = Path(__file__).resolve().parents[1]

# 200-step rollouts of the filtered env, fused and through the wrapper's loops (the scalar kernels), hashed
_CHILD = r"""
import hashlib, json, warnings
import numpy as np
with warnings.catch_warnings(record=True) as seen:
    warnings.simplefilter("always")
    import gymnasium as gym
    import dopcbf_gym
    from dopcbf_gym import _jit as J, kernel as K
    from dopcbf_gym.systems._generated import acc as F
    from dopcbf_gym.envs.graded_acc import GradedACCEnv
    from dopcbf_gym.wrappers import SafetyFilter
    h = hashlib.sha256()
    # the filter in the env's kernel step, and the wrapper's own loops
    for env in (gym.make("dopcbf_gym/GradedACCShielded-v0"), SafetyFilter(GradedACCEnv(), fused=False)):
        obs, _ = env.reset(seed=0)
        h.update(np.asarray(obs).tobytes())
        for _ in range(200):
            obs, *_ = env.step(np.ones(1, np.float32))
            h.update(np.asarray(obs).tobytes())
fns = (K.step_rows_serial, F.decide_loop("dopcbf", "robust", False), F.observe_rows_serial)
print(json.dumps({
    "hash": h.hexdigest(), "dir": str(J.cache_dir()),
    "hits": sum(sum(f.stats.cache_hits.values()) for f in fns),
    "misses": sum(sum(f.stats.cache_misses.values()) for f in fns),
    "cache_warnings": [str(w.message) for w in seen if issubclass(w.category, J.CacheWarning)],
}))
"""


def _env(cache: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "DOPCBF_CACHE_DIR")}
    # compiled in the caller: these tests' subject is the cache (the background compile: tests/test_compiling.py)
    return {**env, "PYTHONPATH": str(ROOT), "DOPCBF_CACHE_DIR": str(cache), "DOPCBF_JIT": "eager", **extra}


def _start(cache: Path, prefix: list[str] | None = None, extra: dict[str, str] | None = None) -> subprocess.Popen:
    return subprocess.Popen(
        [*(prefix or []), sys.executable, "-c", _CHILD],
        env=_env(cache, **(extra or {})),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tempfile.gettempdir(),
    )


def _result(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def filled(tmp_path_factory) -> tuple[Path, dict]:
    """A cache filled by one process (made in new folders: their mode is checked) and a clean load of it."""
    cache = tmp_path_factory.mktemp("cache") / "new" / "base"
    first = _result(_start(cache))
    assert first["misses"] > 0 and not first["cache_warnings"]
    clean = _result(_start(cache))
    assert clean["misses"] == 0 and clean["hits"] >= 3 and not clean["cache_warnings"]
    assert clean["hash"] == first["hash"]  # compiled and loaded code step alike
    return cache, clean


def test_cache_folders_are_created_private_to_the_user(filled):
    cache, clean = filled
    for folder in (cache.parent, cache, Path(clean["dir"])):  # every folder the package created
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700, folder


def _halve(p: Path) -> None:
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


CORRUPTIONS: dict[str, Callable[[Path], None]] = {
    "halved": _halve,
    "index_only": lambda p: _halve(p) if p.suffix == ".nbi" else None,
    "data_only": lambda p: _halve(p) if p.suffix == ".nbc" else None,
    "zero_length": lambda p: p.write_bytes(b""),
    "random_bytes": lambda p: p.write_bytes(os.urandom(p.stat().st_size)),
}


def test_a_damaged_cache_is_discarded_with_one_warning_rebuilt_and_steps_alike(filled, tmp_path):
    cache, clean = filled
    good = _files(cache)
    procs = {}
    for name, corrupt in CORRUPTIONS.items():  # each in its own interpreter, all at once
        folder = tmp_path / name
        shutil.copytree(cache, folder)
        for p in folder.rglob("*"):
            if p.is_file():
                corrupt(p)
        assert _files(folder) != good
        procs[name] = (folder, _start(folder))
    for name, (folder, proc) in procs.items():
        res = _result(proc)
        assert res["hash"] == clean["hash"], name  # the right numbers
        assert len(res["cache_warnings"]) == 1, (name, res["cache_warnings"])  # one warning, naming the folder
        assert res["dir"] in res["cache_warnings"][0] and "cannot be loaded" in res["cache_warnings"][0]
        assert res["misses"] > 0, name
        rebuilt = _files(folder)  # every entry saved again, whole
        assert rebuilt.keys() == good.keys(), name
        for rel, blob in rebuilt.items():
            J._unseal(blob, rel)


def test_damaged_object_code_inside_a_whole_pickle_is_caught_before_llvm(filled, tmp_path):
    # overwritten bytes inside a data file: numba's pickle would still load, and LLVM would abort the
    # process on the object code ("not a valid object file"); the checksum catches it first
    cache, clean = filled
    folder = tmp_path / "flipped"
    shutil.copytree(cache, folder)
    for p in folder.rglob("*.nbc"):
        b = bytearray(p.read_bytes())
        i = b.find(b"\x7fELF")
        b[i : i + 4] = b"XXXX"
        p.write_bytes(bytes(b))
    res = _result(_start(folder))
    assert res["hash"] == clean["hash"] and len(res["cache_warnings"]) == 1


def _read_only_runner(folder: Path) -> list[str] | None:
    """A command prefix under which ``folder`` (already chmod-ed read-only) cannot be written; None if there is none.

    chmod is enough for a user. Root writes through any mode: then the child runs in a private mount
    namespace where ``folder`` is a read-only bind mount (``EROFS`` rather than ``EACCES``).
    """
    if not os.access(folder, os.W_OK):
        return []
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        return None
    script = 'mount --bind "$0" "$0" && mount -o remount,bind,ro "$0" && exec "$@"'
    prefix = ["unshare", "-m", "--propagation", "private", "sh", "-c", script, str(folder)]
    probe = [sys.executable, "-c", f"import os, sys; sys.exit(os.access({str(folder)!r}, os.W_OK))"]
    done = subprocess.run([*prefix, *probe], capture_output=True)
    return prefix if done.returncode == 0 else None


def test_a_read_only_cache_is_loaded_never_written_and_nothing_is_written_elsewhere(filled, tmp_path):
    cache, clean = filled
    ro = tmp_path / "cache"
    shutil.copytree(cache, ro)
    ro_dir = ro / Path(clean["dir"]).name
    for p in ro_dir.rglob("kernel._step_rows-*"):  # one kernel missing: it must be compiled, and not saved
        p.unlink()
    before = _files(ro)
    homes = {k: tmp_path / k.lower() for k in ("HOME", "XDG_CACHE_HOME", "NUMBA_CACHE_DIR")}
    for d in homes.values():
        d.mkdir()  # anything numba would put into ~/.cache/numba or NUMBA_CACHE_DIR would land here
    try:
        for p in sorted(ro.rglob("*"), reverse=True) + [ro]:
            os.chmod(p, 0o500 if p.is_dir() else 0o400)
        prefix = _read_only_runner(ro)
        if prefix is None:
            pytest.skip("cannot make a folder read-only for a child process here (root without unshare)")
        pkg_caches = set(ROOT.rglob("*.nb[ic]"))
        res = _result(_start(ro, prefix, extra={k: str(v) for k, v in homes.items()}))
    finally:
        for p in [ro, *ro.rglob("*")]:
            os.chmod(p, 0o700)
    assert res["hash"] == clean["hash"]
    assert res["hits"] >= 2 and res["misses"] >= 1  # loaded what is there, compiled what is not
    assert len(res["cache_warnings"]) == 1 and str(ro_dir) in res["cache_warnings"][0], res["cache_warnings"]
    assert "not writable" in res["cache_warnings"][0]
    assert _files(ro) == before  # nothing written in the folder
    assert all(not any(d.iterdir()) for d in homes.values())  # nor in ~/.cache/numba or NUMBA_CACHE_DIR
    assert set(ROOT.rglob("*.nb[ic]")) == pkg_caches  # nor in a __pycache__


_MODULE = """
from dopcbf_gym._jit import compiled, maximum


def _twice_positive(x):
    return 2.0 * maximum(x, 0.0)


twice_positive = compiled(_twice_positive)
"""

_MODULE_CHILD = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
import generated
from dopcbf_gym import _jit as J
value = generated.twice_positive(-1.5) + generated.twice_positive(2.0)
st = generated.twice_positive.stats
print(json.dumps({"value": value, "hits": sum(st.cache_hits.values()), "misses": sum(st.cache_misses.values()),
                  "path": st.cache_path, "dir": str(J.cache_dir())}))
"""


def test_compiled_caches_a_function_of_any_file_in_the_cache_folder_only(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    (src / "generated.py").write_text(_MODULE)
    cache = tmp_path / "cache"

    def child() -> dict:
        done = subprocess.run(
            [sys.executable, "-c", _MODULE_CHILD, str(src)],
            env=_env(cache),
            capture_output=True,
            text=True,
            cwd=tmp_path,
            timeout=300,
        )
        assert done.returncode == 0, done.stderr[-3000:]
        return json.loads(done.stdout.strip().splitlines()[-1])

    first, second = child(), child()
    assert first["value"] == second["value"] == 4.0
    assert first["misses"] == 1 and second == {**first, "hits": 1, "misses": 0}  # compiled once, then loaded
    assert first["path"].startswith(first["dir"])  # in the cache folder, not in src/__pycache__
    assert not list(src.rglob("*.nb[ic]"))
