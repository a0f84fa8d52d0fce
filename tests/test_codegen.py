"""The shipped generated modules are what the generator writes now (a stale one would be bypassed)."""

from dopcbf_gym.compile import SHIPPED, load, regenerate_shipped


def test_shipped_generated_modules_are_fresh():
    stale = regenerate_shipped(check=True)
    assert not stale, f"regenerate with dopcbf_gym.compile.regenerate_shipped(): {stale}"


def test_the_shipped_module_is_the_one_loaded():
    import importlib

    for key, modname in SHIPPED.items():
        mod_path, qual = key.split(":")
        cls = getattr(importlib.import_module(mod_path), qual)
        assert load(cls).__name__ == modname


def test_a_class_digest_is_made_once(monkeypatch):
    """``load`` hashes a class's sources once (that was 95 % of building a Filter), and gives the same module."""
    from dopcbf_gym import compile as C
    from dopcbf_gym.systems.acc import ACCSystem

    calls = []
    real = C.source_digest
    monkeypatch.setattr(C, "source_digest", lambda cls: calls.append(cls) or real(cls))
    C._digests.pop(ACCSystem, None)
    first, second = load(ACCSystem), load(ACCSystem)
    assert first is second and calls == [ACCSystem]
    assert real(ACCSystem) == first.DIGEST  # the digest made once is the one the sources give now
