"""What every batched vector env of the package shares: seeding, reset masks, the autoreset modes and
Gymnasium's vector ``info`` conventions, written once over an engine of rows.

A subclass says how to restart rows (:meth:`RowsVectorEnv._reset_rows`), step them
(:meth:`RowsVectorEnv._step_rows`), read the observation and build the info; the base does the rest:

- ``reset(seed=s)`` seeds sub-env ``i`` with ``s + i`` (or takes a list of seeds);
  ``options={"reset_mask": mask}`` restarts only those rows;
- autoreset ``NextStep`` (Gymnasium's default: a done sub-env restarts on the next step, whose
  action for it is ignored; that step returns its reset observation, reward 0, not done),
  ``SameStep`` (restarted within the step; ``info["final_obs"]`` / ``info["final_info"]`` hold the
  episode's last observation and info, with ``_final_obs`` / ``_final_info`` masks) or ``Disabled``
  (stepping a done sub-env is an error until it is reset);
- ``metadata["autoreset_mode"]`` declares the mode; the info is a dict of arrays with ``_key`` masks.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium.spaces import Box
from gymnasium.vector import AutoresetMode, VectorEnv

from dopcbf_gym import _validate as V

_MODES = {m.value: m for m in AutoresetMode}


def autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    if isinstance(mode, AutoresetMode):
        return mode
    if isinstance(mode, str) and mode in _MODES:
        return _MODES[mode]
    raise ValueError(f"autoreset_mode must be an AutoresetMode or one of {sorted(_MODES)}, got {mode!r}")


def with_mask(info: dict, mask: np.ndarray) -> dict:
    """Add Gymnasium's ``_key`` masks (recursively) to a dict of arrays."""
    out = {}
    for k, val in info.items():
        out[k] = with_mask(val, mask) if isinstance(val, dict) else val
        out[f"_{k}"] = mask
    return out


_MISSING = object()


class LazyInfo(dict):
    """A vector info (a dict of arrays with ``_key`` masks) whose entries are made when first read.

    ``layout`` (built once per env) maps each key to a maker ``source -> value``; ``source`` is what one
    step reported (copies: never changed by later steps). Reading ``info[key]`` (or ``get``) makes that entry
    alone; anything that needs every entry (iteration, ``len``, ``items``, ``==``, copies, pickling, removal)
    makes them all first, after which this is a plain dict. Entries set by the caller are ordinary dict
    entries (and win over the layout's). So a step costs the same whatever the number of keys, and a user
    who reads ``info["cost"]`` pays for that entry only.
    """

    __slots__ = ("_layout", "_src", "_full")

    def __init__(self, layout: Mapping[str, Callable[[Any], Any]], source: Any) -> None:
        super().__init__()
        self._layout, self._src, self._full = layout, source, False

    def _fill(self) -> None:
        if not self._full:
            self._full = True
            for k, make in self._layout.items():
                if not dict.__contains__(self, k):
                    dict.__setitem__(self, k, make(self._src))

    def __getitem__(self, key: Any) -> Any:
        v = dict.get(self, key, _MISSING)
        if v is not _MISSING:
            return v
        if self._full or key not in self._layout:
            raise KeyError(key)
        v = self._layout[key](self._src)
        dict.__setitem__(self, key, v)
        return v

    def get(self, key: Any, default: Any = None) -> Any:
        try:
            return self[key]
        except KeyError:
            return default

    def __contains__(self, key: object) -> bool:
        return dict.__contains__(self, key) or (not self._full and key in self._layout)

    def __iter__(self) -> Iterator[Any]:
        self._fill()
        return dict.__iter__(self)

    def __len__(self) -> int:
        self._fill()
        return dict.__len__(self)

    def keys(self):
        self._fill()
        return dict.keys(self)

    def values(self):
        self._fill()
        return dict.values(self)

    def items(self):
        self._fill()
        return dict.items(self)

    def __eq__(self, other: object) -> bool:
        self._fill()
        if isinstance(other, LazyInfo):
            other._fill()
        return dict.__eq__(self, other)

    __hash__ = None

    def __repr__(self) -> str:
        self._fill()
        return dict.__repr__(self)

    def __delitem__(self, key: Any) -> None:
        self._fill()
        dict.__delitem__(self, key)

    def pop(self, key: Any, *default: Any) -> Any:
        self._fill()
        return dict.pop(self, key, *default)

    def popitem(self) -> tuple[Any, Any]:
        self._fill()
        return dict.popitem(self)

    def setdefault(self, key: Any, default: Any = None) -> Any:
        self._fill()
        return dict.setdefault(self, key, default)

    def copy(self) -> dict:
        return dict(self.items())

    def __copy__(self) -> dict:
        return self.copy()

    def __deepcopy__(self, memo: dict) -> dict:
        return copy.deepcopy(dict(self.items()), memo)

    def __reduce__(self) -> Any:  # pickles as the plain dict it stands for
        return dict, (dict(self.items()),)


class RowsVectorEnv(VectorEnv):
    """A ``VectorEnv`` over an engine of ``num_envs`` rows (see the module docstring)."""

    def __init__(self, num_envs: int, max_episode_steps: int | None, mode: AutoresetMode | str) -> None:
        self.num_envs = V.positive_int("num_envs", num_envs)
        self.max_episode_steps = (
            None if max_episode_steps is None else V.positive_int("max_episode_steps", max_episode_steps)
        )
        self.autoreset_mode = autoreset_mode(mode)
        self.metadata = {"autoreset_mode": self.autoreset_mode, "render_modes": []}
        self.render_mode = None
        n = self.num_envs
        self._elapsed = np.zeros(n, dtype=np.int64)
        self._autoreset = np.zeros(n, dtype=bool)
        self._all = np.ones(n, dtype=bool)
        self._all.flags.writeable = False
        self._started = False

    # --- what a subclass provides --------------------------------------------------------------
    def _reset_rows(self, index: np.ndarray, seeds: list[int | None], options: dict[str, Any] | None) -> None:
        raise NotImplementedError

    def _step_rows(self, actions: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any]:
        """Step every row; ``active`` marks the rows whose result is used. Returns ``(reward, terminated, result)``."""
        raise NotImplementedError

    def _observation(self) -> np.ndarray:
        raise NotImplementedError

    def _info(self, res: Any, reset_rows: np.ndarray | None) -> dict[str, Any]:
        """The info of a step (``res``) or of a reset (``res=None``); ``reset_rows`` were just reset."""
        raise NotImplementedError

    def sub_env(self, i: int) -> Any:
        """What attribute access on sub-env ``i`` reaches (SB3's ``get_attr``/``env_method``): the scalar env
        that draws the row's resets where there is one, else this env."""
        return self

    def _check_actions(self, actions: Any) -> np.ndarray:
        """The actions as a float array of ``action_space``'s shape, finite, clipped to its bounds."""
        a = np.asarray(actions, dtype=np.float64)
        shape = tuple(self.action_space.shape or ())
        if a.shape != shape and not (a.ndim == 1 and shape[1:] == (1,) and a.shape == shape[:1]):
            raise ValueError(f"actions must have shape {shape}, got shape {a.shape}")
        a = a.reshape(shape)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"actions must be finite, got {a[~np.isfinite(a)][:3]!r}")
        space = self.single_action_space
        assert isinstance(space, Box), "RowsVectorEnv needs a Box action space"
        return np.clip(a, space.low, space.high)

    # --- the Gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        n = self.num_envs
        super().reset(seed=seed if isinstance(seed, int) else None)
        seeds: list[int | None]
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        elif isinstance(seed, (list, tuple)):
            if len(seed) != n:
                raise ValueError(f"seed list must have length num_envs={n}, got length {len(seed)}")
            seeds = list(seed)
        else:
            raise TypeError(f"seed must be None, an int or a list of num_envs ints, got {seed!r}")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            index = np.arange(n)
        else:
            if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (n,):
                raise TypeError(f"options['reset_mask'] must be a bool numpy array of shape ({n},), got {mask!r}")
            if not mask.any():
                raise ValueError("options['reset_mask'] must contain at least one True value")
            if not self._started and not mask.all():
                raise ValueError("the first reset() must reset every sub-env (reset_mask all True)")
            index = np.flatnonzero(mask)
        self._restart(index, [seeds[i] for i in index], options or None)
        self._started = True
        return self._observation(), self._reset_info(index, self._all if mask is None else mask)

    def _reset_info(self, index: np.ndarray, mask: np.ndarray) -> dict[str, Any]:
        """The info of a reset of the rows ``index``, with ``mask`` as every ``_key`` mask."""
        return with_mask(self._info(None, index), mask)

    def _restart(self, index: np.ndarray, seeds: list[int | None], options: dict[str, Any] | None) -> None:
        self._reset_rows(index, seeds, options)
        self._elapsed[index] = 0
        self._autoreset[index] = False

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError(f"{type(self).__name__}.step() called before reset()")
        n = self.num_envs
        a = self._check_actions(actions)
        mode = self.autoreset_mode
        if mode == AutoresetMode.DISABLED and self._autoreset.any():
            raise RuntimeError(
                f"sub-envs {np.flatnonzero(self._autoreset).tolist()} are done; with autoreset disabled "
                "reset them with reset(options={'reset_mask': ...}) before stepping"
            )
        pending = self._autoreset.copy() if mode == AutoresetMode.NEXT_STEP else np.zeros(n, dtype=bool)
        reward, terminated, res = self._step_rows(a, ~pending)
        self._elapsed += 1
        terminated = terminated.copy()
        truncated = (
            self._elapsed >= self.max_episode_steps if self.max_episode_steps is not None else np.zeros(n, dtype=bool)
        )
        extra: dict[str, Any] = {}
        if pending.any():
            idx = np.flatnonzero(pending)
            self._restart(idx, [None] * len(idx), None)
            reward = reward.copy()
            reward[idx] = 0.0
            terminated[idx] = False
            truncated[idx] = False
        done = terminated | truncated
        if mode == AutoresetMode.SAME_STEP and done.any():
            idx = np.flatnonzero(done)
            final_obs = np.full(n, None, dtype=object)
            fo = self._observation()
            for i in idx:
                final_obs[i] = fo[i]
            final_info = with_mask(self._info(res, None), done.copy())
            self._restart(idx, [None] * len(idx), None)
            extra = {
                "final_obs": final_obs,
                "_final_obs": done.copy(),
                "final_info": final_info,
                "_final_info": done.copy(),
            }
            info = self._info(res, idx)
        else:
            info = self._info(res, np.flatnonzero(pending) if pending.any() else None)
        self._autoreset = done.copy() if mode != AutoresetMode.SAME_STEP else np.zeros(n, dtype=bool)
        info = with_mask(info, self._all)
        info.update(extra)
        return self._observation(), np.asarray(reward, dtype=np.float64), terminated, truncated, info


__all__ = ["LazyInfo", "RowsVectorEnv", "autoreset_mode", "with_mask"]
