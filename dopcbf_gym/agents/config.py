"""Training configuration: the hyperparameter file, the algorithm classes and :class:`TrainConfig`.

A :class:`TrainConfig` is the whole, resolved description of one training run (it is written
to the run's ``config.yaml``). Build one with :meth:`TrainConfig.resolve` (the hyperparameter
file merged with the arguments), or directly when every value is known.
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from dopcbf_gym import _validate as V
from dopcbf_gym.agents.envs_factory import ENGINES, ENV_ID, MAX_TRAIN_SEED
from dopcbf_gym.layers import LAYERS

ALGOS = ("ppo", "ppo_lag", "ppo_pidlag")  # PPO, PPO-Lagrangian and PID-Lagrangian (dopcbf_gym.agents.ppo_lag)
#: the constrained algorithms: one class (PPOLag), each with its multiplier law (dopcbf_gym.agents.lagrangian)
LAGRANGIAN_ALGOS = {"ppo_lag": "gradient", "ppo_pidlag": "pid"}
# keys of the hyperparameter file that are not PPO arguments
SPECIAL_KEYS = (
    "n_timesteps",
    "n_envs",
    "engine",
    "policy",
    "normalize",
    "normalize_kwargs",
    "env_kwargs",
    "checkpoint_freq",
)


def default_hyperparams_path() -> Path:
    return Path(str(resources.files("dopcbf_gym") / "hyperparams" / "ppo.yml"))


def algo_class(algo: str) -> Any:
    """The SB3 algorithm class of ``algo`` (:data:`ALGOS`)."""
    V.choice("algo", algo, ALGOS)
    if algo in LAGRANGIAN_ALGOS:
        from dopcbf_gym.agents.ppo_lag import PPOLag

        return PPOLag
    from stable_baselines3 import PPO

    return PPO


def load_hyperparams(env_id: str = ENV_ID, path: str | os.PathLike | None = None) -> dict[str, Any]:
    """The hyperparameters of ``env_id`` from a YAML file keyed by env id (rl-baselines3-zoo style)."""
    import yaml

    p = Path(path) if path is not None else default_hyperparams_path()
    with open(p) as fh:
        table = yaml.safe_load(fh) or {}
    if env_id not in table:
        raise ValueError(f"no hyperparameters for env id {env_id!r} in {p}; ids there: {sorted(table)}")
    hp = dict(table[env_id])
    check_hyperparam_keys(hp, "ppo", f" for {env_id!r} in {p}")
    return hp


def check_hyperparam_keys(keys: Iterable[str], algo: str = "ppo", where: str = "") -> None:
    """Raise ``ValueError`` naming every key that is neither an argument of ``algo`` nor a special key.

    Given a mapping, its values are checked too (:func:`check_hyperparam_types`)."""
    params = set(inspect.signature(algo_class(algo).__init__).parameters)
    valid = (params - {"self", "env", "policy"}) | set(SPECIAL_KEYS)
    if algo in LAGRANGIAN_ALGOS:
        from dopcbf_gym.agents.lagrangian import LAW_KEYS

        keys = list(keys)
        for key in ("multiplier", "cost_limit"):  # set by the algo and by TrainConfig.cost_limit
            if key in keys:
                raise ValueError(
                    f"hyperparameter {key!r}{where} is set by algo={algo!r} / --cost-limit, not in the file"
                )
        for other, names in LAW_KEYS.items():
            wrong = sorted(set(keys) & set(names)) if other != LAGRANGIAN_ALGOS[algo] else []
            if wrong:
                law = next(a for a, m in LAGRANGIAN_ALGOS.items() if m == other)
                raise ValueError(f"hyperparameter(s) {wrong}{where} belong to algo={law!r}, not to algo={algo!r}")
    unknown = sorted(set(keys) - valid)
    if unknown:
        hints = []
        for k in unknown:
            close = difflib.get_close_matches(k, sorted(valid), n=1)
            hints.append(f"{k!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise ValueError(f"unknown hyperparameter(s) {', '.join(hints)}{where}")
    if isinstance(keys, Mapping):
        check_hyperparam_types(keys, algo, where)


#: the types of the special keys (the algorithm's own arguments are typed by its signature)
SPECIAL_KEY_TYPES = {
    "n_timesteps": "int",
    "n_envs": "int",
    "engine": "str",
    "policy": "str",
    "normalize": "bool",
    "normalize_kwargs": "dict | None",
    "env_kwargs": "dict | None",
    "checkpoint_freq": "int",
}
_TYPE_NAMES = {
    "int": "an int",
    "float": "a number",
    "bool": "a bool (true/false)",
    "str": "a string",
    "dict": "a mapping",
    "list": "a list",
    "None": "null",
    "callable": "a schedule (a callable)",
}


def _alternatives(annotation: Any) -> list[str] | None:
    """The top-level alternatives of a parameter's annotation as type names (``int``, ``float``, ``dict``, ...);
    None when it cannot be checked (no annotation, or an alternative YAML cannot express, such as a class)."""
    if annotation is inspect.Parameter.empty:
        return None
    text = annotation if isinstance(annotation, str) else inspect.formatannotation(annotation)
    parts, depth, cur = [], 0, ""
    for ch in text:
        depth += 1 if ch in "[(" else -1 if ch in "])" else 0
        if ch == "|" and depth == 0:
            parts.append(cur.strip())
            cur = ""
        else:
            cur += ch
    parts.append(cur.strip())
    out = []
    for part in parts:
        base = part.split("[", 1)[0].split(".")[-1]
        name = {
            "Dict": "dict",
            "List": "list",
            "NoneType": "None",
            "Callable": "callable",
            "Schedule": "callable",
            "device": "str",
        }.get(base, base)
        if name not in _TYPE_NAMES:
            return None
        out.append(name)
    return out


def _is(value: Any, name: str) -> bool:
    if name == "None":
        return value is None
    if name == "callable":
        return callable(value)
    if name in ("int", "float") and isinstance(value, bool):
        return False
    types: dict[str, type | tuple[type, ...]] = {
        "int": int,
        "float": (int, float),
        "bool": bool,
        "str": str,
        "dict": Mapping,
        "list": (list, tuple),
    }
    return isinstance(value, types[name])


def check_hyperparam_types(hp: Mapping[str, Any], algo: str = "ppo", where: str = "") -> None:
    """Raise ``TypeError`` naming the first value whose type is not its key's (``n_steps=abc``: an int)."""
    params = inspect.signature(algo_class(algo).__init__).parameters
    for key, value in hp.items():
        alts = _alternatives(SPECIAL_KEY_TYPES[key] if key in SPECIAL_KEY_TYPES else params[key].annotation)
        if alts is None or any(_is(value, a) for a in alts):
            continue
        expected = " or ".join(_TYPE_NAMES[a] for a in dict.fromkeys(alts))
        raise TypeError(f"hyperparameter {key!r} must be {expected}, got {value!r} ({type(value).__name__}){where}")


@dataclass(frozen=True)
class TrainConfig:
    """The resolved configuration of one training run (written to ``config.yaml``).

    ``layer``: the safety layer during training (:data:`~dopcbf_gym.layers.LAYERS`);
    ``hyperparams``: the algorithm's keyword arguments plus ``policy``/``normalize``/
    ``normalize_kwargs``; ``env_kwargs``: :class:`~dopcbf_gym.envs.graded_acc.GradedACCEnv`
    arguments; ``gains``: :class:`~dopcbf_gym.barriers.CBFGains` fields (None: the defaults).
    """

    layer: str = "dopcbf"
    seed: int = 0
    timesteps: int = 100_000
    algo: str = "ppo"
    cost_limit: float | None = None
    n_envs: int = 4
    engine: str = "scalar"
    intervention_penalty: float = 0.0
    checkpoint_freq: int = 20_000
    env_id: str = ENV_ID
    hyperparams_file: str = ""
    hyperparams: dict[str, Any] = field(default_factory=dict)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    gains: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        V.choice("layer", self.layer, LAYERS)
        V.choice("engine", self.engine, ENGINES)
        V.choice("algo", self.algo, ALGOS)
        if self.algo in LAGRANGIAN_ALGOS:
            if self.cost_limit is None:
                raise ValueError(f"algo={self.algo!r} needs a cost_limit (episode cost, >= 0)")
            object.__setattr__(self, "cost_limit", V.nonnegative("cost_limit", self.cost_limit))
        elif self.cost_limit is not None:
            raise ValueError(f"cost_limit is only for algo {sorted(LAGRANGIAN_ALGOS)}, got algo={self.algo!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed <= MAX_TRAIN_SEED:
            raise ValueError(f"seed must be an int in [0, {MAX_TRAIN_SEED}], got {self.seed!r}")
        V.positive_int("timesteps", self.timesteps)
        V.positive_int("n_envs", self.n_envs)
        V.nonnegative("intervention_penalty", self.intervention_penalty)
        V.positive_int("checkpoint_freq", self.checkpoint_freq)
        check_hyperparam_keys(self.hyperparams, self.algo, " in hyperparams")

    @classmethod
    def resolve(
        cls,
        layer: str = "dopcbf",
        seed: int = 0,
        timesteps: int | None = None,
        n_envs: int | None = None,
        engine: str | None = None,
        intervention_penalty: float = 0.0,
        hyperparams_file: str | os.PathLike | None = None,
        env_id: str = ENV_ID,
        env_kwargs: Mapping[str, Any] | None = None,
        gains: Mapping[str, Any] | None = None,
        checkpoint_freq: int | None = None,
        overrides: Mapping[str, Any] | None = None,
        algo: str = "ppo",
        cost_limit: float | None = None,
    ) -> TrainConfig:
        """Merge the hyperparameter file, the arguments and ``overrides`` (PPO keys); None: the file's value."""
        path = Path(hyperparams_file) if hyperparams_file is not None else default_hyperparams_path()
        hp = load_hyperparams(env_id, path)
        extra = dict(overrides or {})
        check_hyperparam_keys(extra, algo)
        hp.update(extra)
        n_timesteps = int(hp.pop("n_timesteps", 100_000))
        hp_n_envs = int(hp.pop("n_envs", 4))
        hp_engine = hp.pop("engine", "scalar")
        ck = int(hp.pop("checkpoint_freq", 20_000))
        ekw = dict(hp.pop("env_kwargs", None) or {})
        ekw.update(dict(env_kwargs or {}))
        return cls(
            layer=layer,
            seed=seed,
            algo=algo,
            cost_limit=None if cost_limit is None else float(cost_limit),
            timesteps=int(timesteps) if timesteps is not None else n_timesteps,
            n_envs=int(n_envs) if n_envs is not None else hp_n_envs,
            engine=engine if engine is not None else hp_engine,
            intervention_penalty=float(intervention_penalty),
            checkpoint_freq=int(checkpoint_freq) if checkpoint_freq is not None else ck,
            env_id=env_id,
            hyperparams_file=str(path),
            hyperparams=hp,
            env_kwargs=ekw,
            gains=dict(gains) if gains is not None else None,
        )

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        """From a ``config.yaml`` mapping."""
        return V.from_mapping(cls, dict(data), "config")


__all__ = [
    "ALGOS",
    "LAGRANGIAN_ALGOS",
    "SPECIAL_KEYS",
    "SPECIAL_KEY_TYPES",
    "TrainConfig",
    "algo_class",
    "check_hyperparam_keys",
    "check_hyperparam_types",
    "default_hyperparams_path",
    "load_hyperparams",
]
