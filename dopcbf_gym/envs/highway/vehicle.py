"""The ego vehicle of the highway env: highway-env's kinematic ``Vehicle`` with the ACC model's
longitudinal dynamics (drag plus the along-road gravity of a road profile)."""

from __future__ import annotations

import numpy as np
from highway_env.vehicle.kinematics import Vehicle

from dopcbf_gym.model import ACCModel
from dopcbf_gym.roads import RoadProfile


class GradedEgoVehicle(Vehicle):
    """highway-env's kinematic vehicle with the ego's longitudinal plant of :class:`ACCModel`.

    Per simulation step ``dt`` [s] (forward Euler, as highway-env integrates every vehicle):
    ``v <- clip(v + dt (u + f_v(v) + d(theta(s))), 0, MAX_SPEED)`` with ``u`` the commanded
    acceleration [m/s^2], ``f_v = -c v^2/M`` (if ``drag``), ``d = -g sin(theta(s))`` and ``s``
    [m] the distance along the lane from the reset position. The speed never goes negative
    (the brakes hold the car, as in :meth:`ACCModel.step`).
    """

    def __init__(self, road, position, heading: float = 0.0, speed: float = 0.0) -> None:
        super().__init__(road, position, heading, speed)
        self.model: ACCModel | None = None
        self.profile: RoadProfile | None = None
        self.drag = True
        self.s0 = 0.0  # lane coordinate at reset [m]
        self.last_accel = 0.0  # total longitudinal acceleration of the last step [m/s^2]

    def attach(self, model: ACCModel, profile: RoadProfile, drag: bool) -> None:
        self.model, self.profile, self.drag = model, profile, drag
        self.s0 = float(self.lane.local_coordinates(self.position)[0])

    @property
    def s(self) -> float:
        """Distance travelled along the lane since reset [m]."""
        return float(self.lane.local_coordinates(self.position)[0]) - self.s0

    def grade_accel(self) -> float:
        """The along-road gravity term ``-g sin(theta(s))`` [m/s^2] at the current position."""
        return float(self.model.disturbance(self.profile.grade(self.s)))

    def longitudinal_accel(self, u: float) -> float:
        """Total acceleration [m/s^2] the plant gives for the command ``u`` [m/s^2] now."""
        drag = self.model.f_v(self.speed) if self.drag else 0.0
        return float(u + drag + self.grade_accel())

    def step(self, dt: float) -> None:
        self.clip_actions()
        crashed = self.crashed
        u = self.action["acceleration"]
        a = u if crashed or self.model is None else self.longitudinal_accel(u)
        delta_f = self.action["steering"]
        beta = np.arctan(0.5 * np.tan(delta_f))
        self.position = (
            self.position + self.speed * np.array([np.cos(self.heading + beta), np.sin(self.heading + beta)]) * dt
        )
        if self.impact is not None:
            self.position = self.position + self.impact
            self.crashed = True
            self.impact = None
        self.heading += self.speed * np.sin(beta) / (self.LENGTH / 2) * dt
        self.speed = min(max(self.speed + a * dt, 0.0), self.MAX_SPEED)
        self.last_accel = a
        self.on_state_update()
