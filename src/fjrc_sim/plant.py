"""The flexible-joint plant of equations (1)-(2), integrated with fixed-step RK4.

    M(q) q'' + C(q, q') q' + G(q) = K (theta - q)          (1)  link side
    J theta'' + D theta' + K (theta - q) = tau              (2)  motor side

Link acceleration comes from Pinocchio's ABA with the elastic torque as joint torque
(``aba(q, q', h)`` = M^-1 (h - C q' - G)), which is several times cheaper than building
and solving M. See ``docs``/README for the sub-step choice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from fjrc_sim.robot import FlexibleJointRobot


@dataclass
class PlantState:
    """q, q' (link side) and theta, theta' (motor side), each (6,), rad and rad/s."""

    q: np.ndarray
    v: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray

    def copy(self) -> "PlantState":
        return PlantState(self.q.copy(), self.v.copy(), self.theta.copy(), self.theta_dot.copy())

    def as_vector(self) -> np.ndarray:
        return np.concatenate([self.q, self.v, self.theta, self.theta_dot])

    @classmethod
    def from_vector(cls, x: np.ndarray) -> "PlantState":
        n = x.size // 4
        return cls(x[:n].copy(), x[n : 2 * n].copy(), x[2 * n : 3 * n].copy(), x[3 * n :].copy())

    def is_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.as_vector())))


class FlexibleJointPlant:
    """Integrates (1)-(2) for one robot (true, possibly scaled, parameters)."""

    def __init__(self, robot: FlexibleJointRobot, state: PlantState) -> None:
        self.robot = robot
        self._model = robot.model
        self._data = robot.model.createData()
        self._k = robot.stiffness_nm_per_rad
        self._d = robot.motor_damping_nm_s_per_rad
        self._j_inv = 1.0 / robot.reflected_inertia_kg_m2
        self.state = state.copy()

    @classmethod
    def at_rest(cls, robot: FlexibleJointRobot, q: np.ndarray) -> "FlexibleJointPlant":
        """Arm still at ``q`` with the springs wound so that K (theta - q) = G(q)."""
        q = np.asarray(q, dtype=float)
        theta = q + robot.gravity(q) / robot.stiffness_nm_per_rad
        zeros = np.zeros_like(q)
        return cls(robot, PlantState(q.copy(), zeros.copy(), theta, zeros.copy()))

    def elastic_torque(self, state: PlantState | None = None) -> np.ndarray:
        """h = K (theta - q), equation (3)."""
        s = self.state if state is None else state
        return self._k * (s.theta - s.q)

    def derivative(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """d/dt [q, q', theta, theta'] for motor torque ``tau``."""
        n = self._k.size
        q, v, theta, theta_dot = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        h = self._k * (theta - q)
        a = pin.aba(self._model, self._data, q, v, h)
        theta_ddot = self._j_inv * (tau - self._d * theta_dot - h)
        return np.concatenate([v, a, theta_dot, theta_ddot])

    def step(self, tau: np.ndarray, duration_s: float, substeps: int) -> PlantState:
        """Advance by ``duration_s`` with ``substeps`` RK4 steps, torque held constant."""
        h = duration_s / substeps
        x = self.state.as_vector()
        f = self.derivative
        for _ in range(substeps):
            k1 = f(x, tau)
            k2 = f(x + 0.5 * h * k1, tau)
            k3 = f(x + 0.5 * h * k2, tau)
            k4 = f(x + h * k3, tau)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        self.state = PlantState.from_vector(x)
        return self.state

    def energy(self, state: PlantState | None = None) -> float:
        """Kinetic + gravitational + spring energy, J (conserved when D = 0, tau = 0)."""
        s = self.state if state is None else state
        kinetic = pin.computeKineticEnergy(self._model, self._data, s.q, s.v)
        potential = pin.computePotentialEnergy(self._model, self._data, s.q)
        motor = 0.5 * np.sum(self.robot.reflected_inertia_kg_m2 * s.theta_dot**2)
        spring = 0.5 * np.sum(self._k * (s.theta - s.q) ** 2)
        return float(kinetic + potential + motor + spring)
