r"""The Lagrange multiplier of PPO-Lagrangian: its two update laws and the advantage it weights.

PPO-Lagrangian (:mod:`dopcbf_gym.agents.ppo_lag`) measures once per rollout the mean episode
cost $\hat J_C$ and asks a multiplier for the new $\lambda \ge 0$; the policy then ascends
$(A^R - \lambda A^C)/(1 + \lambda)$ (:func:`combine_advantages`). Two laws (``multiplier=``):

- ``"gradient"`` (:class:`GradientMultiplier`, algo ``ppo_lag``): OmniSafe's ``Lagrange``, one
  step of Adam or SGD on the loss $-\lambda(\hat J_C - d)$, then $\lambda \leftarrow
  \mathrm{clip}(\lambda, 0, \lambda_{\max})$. With SGD this is projected dual ascent
  $\lambda \leftarrow \max(0, \lambda + \eta(\hat J_C - d))$: pure *integral* control.
- ``"pid"`` (:class:`PIDMultiplier`, algo ``ppo_pidlag``): Stooke, Achiam & Abbeel's PID
  Lagrangian (Algorithm 2 of the paper; OmniSafe's ``PIDLagrangian``), with the error
  $e_k = \hat J_{C,k} - d$ of update $k$:

  $$\begin{aligned}
  I_k &= \mathrm{clip}(I_{k-1} + K_I e_k,\ 0,\ \lambda_{\max}), \quad I_0 = \lambda_{\text{init}} \\
  P_k &= \alpha_p P_{k-1} + (1 - \alpha_p)\, e_k \\
  S_k &= \alpha_d S_{k-1} + (1 - \alpha_d)\, \hat J_{C,k} \\
  D_k &= \max(0,\ S_k - S_{k-\tau}) \\
  \lambda_k &= \mathrm{clip}(K_P P_k + I_k + K_D D_k,\ 0,\ \lambda_{\max})
  \end{aligned}$$

  ($P$: the smoothed error, $S$: the smoothed cost, $\tau$ = ``d_delay`` updates; the
  derivative acts only on a *rising* cost.) Two choices differ from OmniSafe, both on purpose:
  the smoothed values start at the first measurement ($P_1 = e_1$, $S_1 = \hat J_{C,1}$ and
  $S_{k-\tau} = S_1$ for $k \le \tau$) where OmniSafe starts them at 0, which gives a
  spurious positive derivative for the first $\sim 1/(1-\alpha_d)$ updates; and the integral is
  clipped at $\lambda_{\max}$ too (anti-windup), so that a long violation does not keep
  $\lambda$ at its bound long after the cost has come down.

Everything here is plain Python floats and numpy (no torch). A cost limit of 0 is valid: no
law divides by it (OmniSafe issue #384), and with ``upper_bound`` the multiplier stays bounded.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V

#: the multiplier laws (``PPOLag(multiplier=...)``)
MULTIPLIERS = ("gradient", "pid")
#: optimisers of the gradient law (the names of OmniSafe's ``lambda_optimizer`` that are supported)
LAMBDA_OPTIMIZERS = ("Adam", "SGD")
#: torch.optim.Adam defaults (OmniSafe builds the multiplier's Adam with them)
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8
#: the gradient law's defaults (OmniSafe's PPOLag)
GRADIENT_DEFAULTS: dict[str, Any] = {"lambda_lr": 0.035, "lambda_optimizer": "Adam"}
#: the PID law's defaults (chosen on the ACC task, see docs/rl.md "Constrained baselines")
PID_DEFAULTS: dict[str, Any] = {
    "pid_kp": 0.005,
    "pid_ki": 0.0005,
    "pid_kd": 0.005,
    "pid_d_delay": 5,
    "pid_p_ema_alpha": 0.9,
    "pid_d_ema_alpha": 0.9,
}
#: how each law measures the episode cost by default (``PPOLag(cost_estimate=None)``): the gradient law as
#: OmniSafe (the episodes that ended in the rollout), the PID law from the rollout's cost rate (no lag)
COST_ESTIMATE_DEFAULTS = {"gradient": "episodes", "pid": "rollout"}
#: the constructor arguments of each law (PPOLag refuses one law's arguments with the other law)
LAW_KEYS = {"gradient": tuple(GRADIENT_DEFAULTS), "pid": tuple(PID_DEFAULTS)}


def init_lambda_state(optimizer: str = "Adam") -> dict[str, float]:
    """Fresh optimiser state of the gradient law: Adam's moments and step count; SGD has none."""
    V.choice("lambda_optimizer", optimizer, LAMBDA_OPTIMIZERS)
    return {"m": 0.0, "v": 0.0, "t": 0} if optimizer == "Adam" else {}


def lagrange_step(
    lmbda: float,
    jc: float,
    cost_limit: float,
    state: Mapping[str, float] | None,
    lr: float,
    optimizer: str = "Adam",
    upper_bound: float | None = None,
) -> tuple[float, dict[str, float]]:
    """One update of the gradient law, as OmniSafe's ``Lagrange.update_lagrange_multiplier(Jc)``.

    The loss $\\ell(\\lambda) = -\\lambda (J_c - d)$ has the gradient $g = -(J_c - d)$; one step of
    ``optimizer`` (``"SGD"``: $\\lambda - \\eta g$; ``"Adam"``: torch's Adam with betas (0.9, 0.999),
    eps 1e-8, no weight decay, reproduced in plain floats) is taken and the result is clamped to
    $[0, \\text{upper\\_bound}]$ (``None``: no upper bound). Pure: ``state`` (from :func:`init_lambda_state`
    or a previous call; ``None`` = fresh) is not modified, the new state is returned.

    :return: ``(new_lambda, new_state)``
    """
    lmbda = V.nonnegative("lagrangian_multiplier", lmbda)
    jc = V.finite("Jc (mean episode cost)", jc)
    cost_limit = V.nonnegative("cost_limit", cost_limit)
    lr = V.positive("lambda_lr", lr)
    V.choice("lambda_optimizer", optimizer, LAMBDA_OPTIMIZERS)
    if upper_bound is not None:
        upper_bound = V.nonnegative("lagrangian_upper_bound", upper_bound)
    grad = -(jc - cost_limit)  # d/d(lambda) of -lambda * (Jc - cost_limit)
    if optimizer == "SGD":
        new = lmbda - lr * grad
        new_state: dict[str, float] = {}
    else:
        st = dict(state) if state else init_lambda_state("Adam")
        b1, b2 = ADAM_BETAS
        t = int(st.get("t", 0)) + 1
        m = b1 * float(st.get("m", 0.0)) + (1.0 - b1) * grad
        v = b2 * float(st.get("v", 0.0)) + (1.0 - b2) * grad * grad
        # torch.optim.Adam (single-tensor path): p -= lr / bc1 * m / (sqrt(v) / sqrt(bc2) + eps)
        bc1, bc2 = 1.0 - b1**t, 1.0 - b2**t
        new = lmbda - (lr / bc1) * m / (math.sqrt(v) / math.sqrt(bc2) + ADAM_EPS)
        new_state = {"m": m, "v": v, "t": t}
    return _clip(new, upper_bound), new_state


def _clip(x: float, upper_bound: float | None) -> float:
    x = max(0.0, x)
    return float(x if upper_bound is None else min(x, upper_bound))


def _bound(upper_bound: float | None) -> float | None:
    return None if upper_bound is None else V.positive("lagrangian_upper_bound", upper_bound)


@dataclass
class GradientMultiplier:
    """The gradient law (:func:`lagrange_step`) with its state; ``update(jc)`` returns the new $\\lambda$."""

    cost_limit: float
    value: float = 0.001
    lr: float = GRADIENT_DEFAULTS["lambda_lr"]
    optimizer: str = GRADIENT_DEFAULTS["lambda_optimizer"]
    upper_bound: float | None = None
    state: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.cost_limit = V.nonnegative("cost_limit", self.cost_limit)
        self.lr = V.positive("lambda_lr", self.lr)
        if not isinstance(self.optimizer, str):
            raise TypeError(f"lambda_optimizer must be a str, got {self.optimizer!r}")
        self.optimizer = V.choice("lambda_optimizer", self.optimizer, LAMBDA_OPTIMIZERS)
        self.upper_bound = _bound(self.upper_bound)
        self.value = _init_value(self.value, self.upper_bound)
        self.state = dict(self.state) or init_lambda_state(self.optimizer)

    def update(self, jc: float) -> float:
        self.value, self.state = lagrange_step(
            self.value, jc, self.cost_limit, self.state, self.lr, self.optimizer, self.upper_bound
        )
        return self.value

    def set(self, value: float) -> None:
        """Set $\\lambda$ (the optimiser state is kept)."""
        self.value = _init_value(value, self.upper_bound)


@dataclass
class PIDMultiplier:
    """The PID law (module docstring) with its state; ``update(jc)`` returns the new $\\lambda$.

    :param kp: proportional gain $K_P$ on the smoothed error (>= 0, unit 1/cost)
    :param ki: integral gain $K_I$ (>= 0, unit 1/cost per update)
    :param kd: derivative gain $K_D$ on the smoothed cost's rise over ``d_delay`` updates (>= 0)
    :param d_delay: $\\tau$, the updates between the two smoothed costs the derivative compares (>= 1)
    :param p_ema_alpha: $\\alpha_p$ in [0, 1): smoothing of the error (0: none)
    :param d_ema_alpha: $\\alpha_d$ in [0, 1): smoothing of the cost for the derivative (0: none)
    :param value: $\\lambda_{\\text{init}}$, also the initial integral $I_0$
    :param upper_bound: $\\lambda_{\\max}$ for $\\lambda$ and the integral (``None``: unbounded)
    """

    cost_limit: float
    kp: float = PID_DEFAULTS["pid_kp"]
    ki: float = PID_DEFAULTS["pid_ki"]
    kd: float = PID_DEFAULTS["pid_kd"]
    d_delay: int = PID_DEFAULTS["pid_d_delay"]
    p_ema_alpha: float = PID_DEFAULTS["pid_p_ema_alpha"]
    d_ema_alpha: float = PID_DEFAULTS["pid_d_ema_alpha"]
    value: float = 0.001
    upper_bound: float | None = None
    integral: float | None = None
    error_ema: float | None = None  # P_k; None until the first measurement
    cost_history: list[float] = field(default_factory=list)  # S_{k-tau} .. S_k
    last_terms: dict[str, float] = field(default_factory=dict)  # P, I, D of the last update (logged)

    def __post_init__(self) -> None:
        self.cost_limit = V.nonnegative("cost_limit", self.cost_limit)
        self.kp = V.nonnegative("pid_kp", self.kp)
        self.ki = V.nonnegative("pid_ki", self.ki)
        self.kd = V.nonnegative("pid_kd", self.kd)
        if isinstance(self.d_delay, bool) or not isinstance(self.d_delay, (int, np.integer)) or self.d_delay < 1:
            raise ValueError(f"pid_d_delay must be an int >= 1 (updates), got {self.d_delay!r}")
        self.d_delay = int(self.d_delay)
        for name in ("p_ema_alpha", "d_ema_alpha"):
            a = V.finite(f"pid_{name}", getattr(self, name))
            if not 0.0 <= a < 1.0:
                raise ValueError(f"pid_{name} must be in [0, 1) (0: no smoothing), got {a!r}")
            setattr(self, name, a)
        self.upper_bound = _bound(self.upper_bound)
        self.value = _init_value(self.value, self.upper_bound)
        if self.integral is None:
            self.integral = self.value

    def update(self, jc: float) -> float:
        jc = V.finite("Jc (mean episode cost)", jc)
        err = jc - self.cost_limit
        assert self.integral is not None
        self.integral = _clip(self.integral + self.ki * err, self.upper_bound)
        if self.error_ema is None:  # first measurement: the smoothed values start there
            self.error_ema, self.cost_history = err, [jc]
        else:
            self.error_ema = self.p_ema_alpha * self.error_ema + (1.0 - self.p_ema_alpha) * err
            smoothed = self.d_ema_alpha * self.cost_history[-1] + (1.0 - self.d_ema_alpha) * jc
            self.cost_history = [*self.cost_history, smoothed][-(self.d_delay + 1) :]
        deriv = max(0.0, self.cost_history[-1] - self.cost_history[0])
        self.last_terms = {"p": self.error_ema, "i": self.integral, "d": deriv}
        self.value = _clip(self.kp * self.error_ema + self.integral + self.kd * deriv, self.upper_bound)
        return self.value

    def set(self, value: float) -> None:
        """Set $\\lambda$ and the integral to ``value`` (the smoothed terms are kept)."""
        self.value = self.integral = _init_value(value, self.upper_bound)


Multiplier = GradientMultiplier | PIDMultiplier


def _init_value(value: Any, upper_bound: float | None) -> float:
    lam = V.nonnegative("lagrangian_multiplier_init", value)
    if upper_bound is not None and lam > upper_bound:
        raise ValueError(
            f"lagrangian_multiplier_init must be <= lagrangian_upper_bound, got {value!r} > {upper_bound!r}"
        )
    return lam


def make_multiplier(
    multiplier: str,
    cost_limit: float,
    init: float = 0.001,
    upper_bound: float | None = None,
    **law_kwargs: Any,
) -> Multiplier:
    """The multiplier of law ``multiplier`` from ``PPOLag``'s keyword names (``lambda_lr``, ``pid_kp``, ...).

    A keyword of the other law, or an unknown one, is a ``ValueError`` naming it; ``None`` values
    mean the law's default.
    """
    if not isinstance(multiplier, str):
        raise TypeError(f"multiplier must be a str, got {multiplier!r}")
    V.choice("multiplier", multiplier, MULTIPLIERS)
    given = {k: v for k, v in law_kwargs.items() if v is not None}
    other = next(m for m in MULTIPLIERS if m != multiplier)
    wrong = sorted(set(given) & set(LAW_KEYS[other]))
    if wrong:
        raise ValueError(f"{', '.join(wrong)} belong(s) to multiplier={other!r}, not to multiplier={multiplier!r}")
    unknown = sorted(set(given) - set(LAW_KEYS[multiplier]))
    if unknown:
        raise ValueError(f"unknown multiplier argument(s) {unknown}; {multiplier!r} takes {list(LAW_KEYS[multiplier])}")
    if multiplier == "gradient":
        kw = {**GRADIENT_DEFAULTS, **given}
        return GradientMultiplier(cost_limit, init, kw["lambda_lr"], kw["lambda_optimizer"], upper_bound)
    kw = {**PID_DEFAULTS, **given}
    return PIDMultiplier(
        cost_limit,
        kw["pid_kp"],
        kw["pid_ki"],
        kw["pid_kd"],
        kw["pid_d_delay"],
        kw["pid_p_ema_alpha"],
        kw["pid_d_ema_alpha"],
        init,
        upper_bound,
    )


def combine_advantages(
    adv_r: np.ndarray,
    adv_c: np.ndarray,
    lmbda: float,
    standardize_reward: bool = True,
    standardize_cost: bool = False,
) -> np.ndarray:
    """OmniSafe's PPOLag advantage: ``(A_R - lambda * A_C) / (1 + lambda)`` after the buffer-wide preprocessing.

    ``A_R`` is standardised over the whole buffer (``standardize_reward``), ``A_C`` is centred over the
    whole buffer and, with ``standardize_cost``, also divided by its std (population std + 1e-8, as
    OmniSafe's buffer). Shapes are kept; the result is float32.
    """
    lmbda = V.nonnegative("lagrangian_multiplier", lmbda)
    adv_r = np.asarray(adv_r, dtype=np.float64)
    adv_c = np.asarray(adv_c, dtype=np.float64)
    if adv_r.shape != adv_c.shape:
        raise ValueError(f"reward and cost advantages must have the same shape, got {adv_r.shape} and {adv_c.shape}")
    if standardize_reward:
        adv_r = (adv_r - adv_r.mean()) / (adv_r.std() + 1e-8)
    adv_c = adv_c - adv_c.mean()
    if standardize_cost:
        adv_c = adv_c / (adv_c.std() + 1e-8)
    return ((adv_r - lmbda * adv_c) / (1.0 + lmbda)).astype(np.float32)


__all__ = [
    "COST_ESTIMATE_DEFAULTS",
    "GRADIENT_DEFAULTS",
    "LAMBDA_OPTIMIZERS",
    "LAW_KEYS",
    "MULTIPLIERS",
    "PID_DEFAULTS",
    "GradientMultiplier",
    "Multiplier",
    "PIDMultiplier",
    "combine_advantages",
    "init_lambda_state",
    "lagrange_step",
    "make_multiplier",
]
