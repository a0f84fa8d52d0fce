"""The paper's cruise objective as a control Lyapunov function: its row and its minimiser.

``V = (v - v_r)^2`` [m^2/s^2]; the CLF condition ``dV/dt <= -gamma V`` is the row
``w u + c <= slack`` with ``w = 2 (v - v_r)`` [m/s] and ``c = w (f_v + d_hat) + gamma V``
[m^2/s^3]. The nominal controller (:mod:`dopcbf_gym.agents.nominal`) and the road study's
kernel (:mod:`dopcbf_gym.kernel`) use these formulas (floats or rows).
"""

from __future__ import annotations

from dopcbf_gym._jit import jitable, where
from dopcbf_gym.model import drag_accel


@jitable
def clf_row(v, d_hat, drag_per_mass: float, v_ref: float, gamma: float):
    """``(w, c)`` of the CLF row ``w u + c <= slack`` (floats or rows).

    ``w = dV/dv = 2 (v - v_r)`` [m/s], ``c = w (f_v + d_hat) + gamma V`` [m^2/s^3].
    """
    e = v - v_ref
    w = 2.0 * e
    return w, w * (drag_accel(v, drag_per_mass) + d_hat) + gamma * e * e


@jitable
def clf_minimiser(v, d_hat, drag_per_mass: float, v_ref: float, gamma: float, p: float):
    """Minimiser [m/s^2] of ``u^2 + p max(0, w u + c)^2`` over all ``u`` (floats or rows)."""
    w, c = clf_row(v, d_hat, drag_per_mass, v_ref, gamma)
    return where(c > 0.0, -p * w * c / (1.0 + p * w * w), 0.0 * c)


__all__ = ["clf_minimiser", "clf_row"]
