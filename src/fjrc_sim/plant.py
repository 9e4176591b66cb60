"""The flexible-joint plant of equations (1)-(2), integrated with fixed-step RK4.

    M(q) q'' + C(q, q') q' + G(q) = K (theta - q)          (1)  link side
    J theta'' + D theta' + K (theta - q) = tau              (2)  motor side

Link acceleration comes from Pinocchio's ABA with the elastic torque as joint torque
(``aba(q, q', h)`` = M^-1 (h - C q' - G)), several times cheaper than building and
solving M.

Why RK4 with a few sub-steps, and how it is made cheap
-------------------------------------------------------
The elastic modes are lightly damped oscillations (modal damping ratios 2e-4 to 1e-2 with
the 165 kg payload, down to 2e-5 for the wrist without it), so the method must neither
damp them nor shift them: implicit or L-stable methods damp them away, and adaptive
solvers gain nothing on oscillations that never decay. Classic RK4 adds a damping ratio
of about (w h)^5 / 144 and a relative frequency error of about (w h)^4 / 120 to a mode at
w. :class:`fjrc_sim.simulator.Simulator` takes the fewest sub-steps per 1 ms period that
keep the added damping of the stiffest mode of the plant it simulates (over 64 sampled
poses) at most 1e-5 (:func:`fjrc_sim.modes.rk4_substeps`):

    scenario             stiffest mode            sub-steps   w h     added damping
    nominal (165 kg)     619 rad/s (99 Hz)            3       0.21    2.6e-6
    inertia / stiffness  518-730 rad/s                2-3     0.18-0.26  1.4e-6 - 8.0e-6
    +-30 %
    payload 0 kg         1766 rad/s (281 Hz)          7       0.25    7.0e-6

Accuracy at these sub-steps, 1 s under a varying torque against DOP853 at 1e-12: 2e-8 rad
(165 kg) and 5e-7 rad (no payload, the ringing wrist), against 1e-5 required; energy drift
over 2 s of undamped free swinging: 6e-8 of the peak kinetic energy (tests/test_plant.py).

In one right-hand side only the link acceleration is nonlinear. Everything else
(q' = v, theta' = theta_dot, the motor equation with tau held over the period) is one
constant matrix acting on the state augmented with a constant 1, so a stage costs the
stage point (2 ufuncs), one matrix-vector product, the elastic torque as a second small
product, one ABA call and a copy, all on preallocated buffers; the four slopes are
combined with one product per sub-step. Per sub-step that is about 25 Python-level calls
instead of about 60, and about 30 % less time (ABA itself is about half of what is left).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from fjrc_sim.robot import FlexibleJointRobot

# RK4 stage offsets and weights (Butcher tableau of the classic method).
_STAGE_OFFSETS = (0.0, 0.5, 0.5, 1.0)
_WEIGHTS = np.array([1.0, 2.0, 2.0, 1.0]) / 6.0


@dataclass
class PlantState:
    """q, q' (link side) and theta, theta' (motor side), each (6,), rad and rad/s."""

    q: np.ndarray
    v: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray

    def copy(self) -> PlantState:
        return PlantState(self.q.copy(), self.v.copy(), self.theta.copy(), self.theta_dot.copy())

    def as_vector(self) -> np.ndarray:
        return np.concatenate([self.q, self.v, self.theta, self.theta_dot])

    @classmethod
    def from_vector(cls, x: np.ndarray) -> PlantState:
        n = x.size // 4
        return cls(x[:n].copy(), x[n : 2 * n].copy(), x[2 * n : 3 * n].copy(), x[3 * n :].copy())

    def is_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.as_vector())))


class FlexibleJointPlant:
    """Integrates (1)-(2) for one robot (true, possibly scaled, parameters).

    The state lives in one preallocated vector ``[q, v, theta, theta_dot, 1]`` (25,);
    :attr:`state` returns a copy as a :class:`PlantState`.
    """

    def __init__(self, robot: FlexibleJointRobot, state: PlantState) -> None:
        self.robot = robot
        self._model = robot.model
        self._data = robot.model.createData()
        n = robot.model.nv
        self._n = n
        self._k = robot.stiffness_nm_per_rad
        self._d = robot.motor_damping_nm_s_per_rad
        self._j_inv = 1.0 / robot.reflected_inertia_kg_m2
        size = 4 * n + 1
        q, v, theta, theta_dot = (slice(i * n, (i + 1) * n) for i in range(4))
        one = 4 * n
        self._blocks = (q, v, theta, theta_dot)

        # d/dt x = linear @ x, except the link-acceleration rows (filled by ABA). The last
        # column carries tau / J (set per step); the last row is 0, so x[-1] stays 1.
        linear = np.zeros((size, size))
        eye = np.eye(n)
        linear[q, v] = eye
        linear[theta, theta_dot] = eye
        linear[theta_dot, q] = np.diag(self._k * self._j_inv)
        linear[theta_dot, theta] = np.diag(-self._k * self._j_inv)
        linear[theta_dot, theta_dot] = np.diag(-self._d * self._j_inv)
        self._linear = linear
        self._torque_column = linear[theta_dot, one]  # view: tau / J goes here
        # h = K (theta - q) = elastic @ x
        elastic = np.zeros((n, size))
        elastic[:, q] = np.diag(-self._k)
        elastic[:, theta] = np.diag(self._k)
        self._elastic = elastic

        self._x = np.zeros(size)
        self._x[one] = 1.0
        self._stage = np.zeros(size)
        self._slopes = np.zeros((4, size))
        self._increment = np.zeros(size)
        self._h = np.zeros(n)
        self._weights = np.zeros(4)
        # 0-d arrays: numpy multiplies by them faster than by Python floats
        self._offsets = [np.zeros(()) for _ in _STAGE_OFFSETS]
        self._step_s = 0.0
        # Per stage: (point, its q view, its v view, its slope, the slope's link-acceleration
        # view, the previous stage's slope, the offset c_i h), built once: stage 0 evaluates
        # at x itself, the others at the stage buffer.
        self._stages = [
            (
                point,
                point[q],
                point[v],
                self._slopes[i],
                self._slopes[i, v],
                self._slopes[i - 1],
                self._offsets[i],
            )
            for i, point in enumerate((self._x, self._stage, self._stage, self._stage))
        ]
        self.state = state

    @classmethod
    def at_rest(cls, robot: FlexibleJointRobot, q: np.ndarray) -> FlexibleJointPlant:
        """Arm still at ``q`` with the springs wound so that K (theta - q) = G(q)."""
        q = np.asarray(q, dtype=float)
        theta = q + robot.gravity(q) / robot.stiffness_nm_per_rad
        zeros = np.zeros_like(q)
        return cls(robot, PlantState(q.copy(), zeros.copy(), theta, zeros.copy()))

    @property
    def state(self) -> PlantState:
        """A copy of the current state."""
        return PlantState.from_vector(self._x[: 4 * self._n])

    @state.setter
    def state(self, state: PlantState) -> None:
        for block, values in zip(self._blocks, (state.q, state.v, state.theta, state.theta_dot)):
            self._x[block] = values

    @property
    def state_vector(self) -> np.ndarray:
        """Read-only view of ``[q, v, theta, theta_dot]`` (24,), valid until the next step."""
        view = self._x[: 4 * self._n]
        view.flags.writeable = False
        return view

    def elastic_torque(self, state: PlantState | None = None) -> np.ndarray:
        """h = K (theta - q), equation (3), Nm."""
        s = self.state if state is None else state
        return self._k * (s.theta - s.q)

    def derivative(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """d/dt [q, q', theta, theta'] (24,) for motor torque ``tau`` (Nm).

        Written out term by term, independently of the matrix form :meth:`step` uses, so
        reference integrations (tests) built on it cross-check that form.
        """
        n = self._n
        q, v, theta, theta_dot = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        h = self._k * (theta - q)
        a = pin.aba(self._model, self._data, q, v, h)
        theta_ddot = self._j_inv * (tau - self._d * theta_dot - h)
        return np.concatenate([v, a, theta_dot, theta_ddot])

    def step(self, tau: np.ndarray, duration_s: float, substeps: int) -> PlantState:
        """Advance by ``duration_s`` with ``substeps`` RK4 steps, torque ``tau`` (Nm) held."""
        self.advance(tau, duration_s, substeps)
        return self.state

    def advance(self, tau: np.ndarray, duration_s: float, substeps: int) -> None:
        """As :meth:`step`, without building a :class:`PlantState` (the 1 kHz path)."""
        h = duration_s / substeps
        if h != self._step_s:
            np.multiply(_WEIGHTS, h, out=self._weights)
            for offset, c in zip(self._offsets, _STAGE_OFFSETS):
                offset[()] = c * h
            self._step_s = h
        np.multiply(tau, self._j_inv, out=self._torque_column)
        x, stage, increment = self._x, self._stage, self._increment
        linear, elastic, torque, model, data = self._linear, self._elastic, self._h, self._model, self._data
        stages = self._stages
        for _ in range(substeps):
            for i, (point, q, v, slope, acceleration, previous, offset) in enumerate(stages):
                if i:
                    np.multiply(previous, offset, out=increment)
                    np.add(x, increment, out=stage)
                np.matmul(linear, point, out=slope)
                np.matmul(elastic, point, out=torque)
                acceleration[:] = pin.aba(model, data, q, v, torque)
            np.matmul(self._weights, self._slopes, out=increment)
            np.add(x, increment, out=x)

    def energy(self, state: PlantState | None = None) -> float:
        """Kinetic + gravitational + spring energy, J (conserved when D = 0, tau = 0)."""
        s = self.state if state is None else state
        kinetic = pin.computeKineticEnergy(self._model, self._data, s.q, s.v)
        potential = pin.computePotentialEnergy(self._model, self._data, s.q)
        motor = 0.5 * np.sum(self.robot.reflected_inertia_kg_m2 * s.theta_dot**2)
        spring = 0.5 * np.sum(self._k * (s.theta - s.q) ** 2)
        return float(kinetic + potential + motor + spring)
