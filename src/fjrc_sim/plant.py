"""The flexible-joint plant of equations (1)-(2), integrated with fixed-step RK4.

    M(q) q'' + C(q, q') q' + G(q) = K (theta - q)                    (1)  link side
    J theta'' + D theta' + tau_f(theta') + K (theta - q) = tau        (2)  motor side

tau_f is the motor-side friction of :mod:`fjrc_sim.friction` (Coulomb, Stribeck and viscous with
a smooth sign), given as ``FlexibleJointPlant(..., friction=...)``; without it (None or
:meth:`FrictionModel.none`) the term is absent and (2) is the linear J theta'' + D theta' +
K (theta - q) = tau.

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
(q' = v, theta' = theta_dot, the motor equation with tau held over the period) is linear
and constant, so every RK4 stage point, and the sub-step's result, is a constant matrix
times the work vector [x, tau / J, a_1 .. a_4] (the a_i: the stages' link accelerations).
A stage then costs one small product (its point q, v, h), one ABA call and one copy, on
preallocated buffers, and the sub-step one more product and a copy: 10 numpy/Pinocchio
calls per sub-step (about 60 for the textbook form). A 1 ms period of the nominal plant (3 sub-steps)
costs about 90 us, against about 145 us for a 25-call form and about 350 us textbook; ABA is
about half of it.

With friction
-------------
tau_f(theta') is nonlinear, so the motor equation is not linear in the work vector and
the matrix form above does not hold: with non-zero friction the numpy form takes classic RK4 on
:meth:`FlexibleJointPlant.derivative`, the textbook form's cost (it is the reference; the 1 kHz
path is the compiled one). Friction also changes how many sub-steps RK4 needs: near
theta' = 0 the smooth sign makes tau_f rise with slope Fs / w_eps, a fast real pole of about
(Fs / w_eps) / J per axis on top of the elastic modes, which the sub-steps must resolve as well
(:func:`fjrc_sim.modes.friction_substeps`, chosen by :func:`fjrc_sim.simulator.choose_substeps`).

Compiled (the default, simulator parameter ``integrator_implementation: compiled``)
-----------------------------------------------------------------------------------
The same RK4 on the same equations, the whole period in one call into C++
(``fjrc_kernel``, built from ``kernel/`` at the repository root): Pinocchio's ABA, used
header-only on a copy of this robot's model rebuilt from plain arrays (:func:`compiled_step`),
and the stages written out as in :meth:`FlexibleJointPlant.derivative`. It agrees with the
matrix form above to 4e-12 relative or better over a period (tests/test_kernel.py); with friction
it evaluates tau_f as :meth:`fjrc_sim.friction.FrictionModel.torque` does, in each stage, and
agrees with the numpy RK4 to the rounding of the two (tests/test_friction.py). Besides its
own cost, each Python or numpy call left on the 1 kHz path costs several times more in a
realtime run than in a hot loop (caches gone cold while the process waits for the next
period), which a single call avoids (``fjrc-bench``: ``plant_period_us_*``).
"""

from __future__ import annotations

from dataclasses import dataclass

import fjrc_kernel
import numpy as np
import pinocchio as pin

from fjrc_sim.friction import FrictionModel
from fjrc_sim.robot import FlexibleJointRobot, model_arrays

# RK4 stage offsets and weights (Butcher tableau of the classic method).
_STAGE_OFFSETS = (0.0, 0.5, 0.5, 1.0)
_WEIGHTS = np.array([1.0, 2.0, 2.0, 1.0]) / 6.0
# How FlexibleJointPlant.advance integrates: one call into fjrc_kernel, or the numpy form below
# (the reference the compiled one is tested against)
INTEGRATOR_IMPLEMENTATIONS = ("compiled", "numpy")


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

    The state ``[q, v, theta, theta_dot]`` (24,) lives at the head of one preallocated work
    vector (see :meth:`advance`); :attr:`state` returns a copy as a :class:`PlantState`.
    ``implementation`` is one of :data:`INTEGRATOR_IMPLEMENTATIONS`; ``friction`` the motor-side
    tau_f of (2), None (or a zero model) for none.
    """

    def __init__(
        self,
        robot: FlexibleJointRobot,
        state: PlantState,
        implementation: str = "compiled",
        friction: FrictionModel | None = None,
    ) -> None:
        if implementation not in INTEGRATOR_IMPLEMENTATIONS:
            raise ValueError(
                f"implementation must be one of {INTEGRATOR_IMPLEMENTATIONS}, got {implementation!r}"
            )
        n = robot.model.nv
        if friction is not None and friction.coulomb_nm.size != n:
            raise ValueError(f"friction has {friction.coulomb_nm.size} axes, the robot {n} joints")
        self.robot = robot
        self.implementation = implementation
        self.friction = FrictionModel.none(n) if friction is None else friction
        # None when there is no friction: the plant is then the same computation as without it
        self._friction = None if self.friction.is_zero else self.friction
        self._kernel = compiled_step(robot, self._friction) if implementation == "compiled" else None
        self._model = robot.model
        self._data = robot.model.createData()
        self._n = n
        self._k = robot.stiffness_nm_per_rad
        self._d = robot.motor_damping_nm_s_per_rad
        self._j_inv = 1.0 / robot.reflected_inertia_kg_m2
        q, v, theta, theta_dot = (slice(i * n, (i + 1) * n) for i in range(4))
        self._blocks = (q, v, theta, theta_dot)

        # d/dt x = A x + B u + E a with u = tau / J and a the link acceleration (ABA) at
        # z = Z x = [q, v, h = K (theta - q)]
        size = 4 * n
        a = np.zeros((size, size))
        eye = np.eye(n)
        a[q, v] = eye
        a[theta, theta_dot] = eye
        a[theta_dot, q] = np.diag(self._k * self._j_inv)
        a[theta_dot, theta] = np.diag(-self._k * self._j_inv)
        a[theta_dot, theta_dot] = np.diag(-self._d * self._j_inv)
        z = np.zeros((3 * n, size))
        z[:n, q] = eye
        z[n : 2 * n, v] = eye
        z[2 * n :, q] = np.diag(-self._k)
        z[2 * n :, theta] = np.diag(self._k)
        self._a, self._z = a, z

        # work vector w = [x (24), u (6), a_1 .. a_4 (6 each)]: every RK4 stage point and the
        # step's result are linear in it (matrices built per step size in _stage_matrices)
        self._w = np.zeros(size + n + 4 * n)
        self._x = self._w[:size]
        self._u = self._w[size : size + n]
        self._stage_input = np.zeros(3 * n)
        self._next_x = np.zeros(size)
        self._step_s = 0.0
        self._stages: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._result_matrix = np.zeros((size, self._w.size))
        self.state = state

    @classmethod
    def at_rest(
        cls,
        robot: FlexibleJointRobot,
        q: np.ndarray,
        implementation: str = "compiled",
        friction: FrictionModel | None = None,
    ) -> FlexibleJointPlant:
        """Arm still at ``q`` with the springs wound so that K (theta - q) = G(q)."""
        q = np.asarray(q, dtype=float)
        theta = q + robot.gravity(q) / robot.stiffness_nm_per_rad
        zeros = np.zeros_like(q)
        return cls(robot, PlantState(q.copy(), zeros.copy(), theta, zeros.copy()), implementation, friction)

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
        reference integrations (tests) built on it cross-check that form; the friction torque
        tau_f(theta') enters only when the plant has friction.
        """
        n = self._n
        q, v, theta, theta_dot = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        h = self._k * (theta - q)
        a = pin.aba(self._model, self._data, q, v, h)
        if self._friction is None:
            theta_ddot = self._j_inv * (tau - self._d * theta_dot - h)
        else:
            theta_ddot = self._j_inv * (tau - self._d * theta_dot - h - self._friction.torque(theta_dot))
        return np.concatenate([v, a, theta_dot, theta_ddot])

    def step(self, tau: np.ndarray, duration_s: float, substeps: int) -> PlantState:
        """Advance by ``duration_s`` with ``substeps`` RK4 steps, torque ``tau`` (Nm) held."""
        self.advance(tau, duration_s, substeps)
        return self.state

    def advance(self, tau: np.ndarray, duration_s: float, substeps: int) -> None:
        """As :meth:`step`, without building a :class:`PlantState` (the 1 kHz path).

        Compiled: one call, which advances the state in place (``tau`` a float64 array of 6).
        numpy: per sub-step, for each of the four stages one product gives its point z_i
        (q, v, h) from the work vector, one ABA call its link acceleration a_i, stored into the
        work vector; one last product gives the new state: 10 numpy/Pinocchio calls per sub-step.
        With friction the numpy form is classic RK4 on :meth:`derivative` instead (the matrix form
        holds only for a linear motor equation, module docstring).
        """
        if self._kernel is not None:
            self._kernel.advance(self._x, tau, duration_s, substeps)
            return
        if self._friction is not None:
            self._advance_on_derivative(tau, duration_s, substeps)
            return
        step_s = duration_s / substeps
        if step_s != self._step_s:
            self._stage_matrices(step_s)
        np.multiply(tau, self._j_inv, out=self._u)
        x, w, z, next_x = self._x, self._w, self._stage_input, self._next_x
        q, v, h = z[: self._n], z[self._n : 2 * self._n], z[2 * self._n :]
        # np.dot with out= is about 25 % cheaper than np.matmul on these small products
        model, data, aba, dot = self._model, self._data, pin.aba, np.dot
        stages, result = self._stages, self._result_matrix
        for _ in range(substeps):
            for matrix, inputs, acceleration in stages:
                dot(matrix, inputs, out=z)
                acceleration[:] = aba(model, data, q, v, h)
            dot(result, w, out=next_x)
            x[:] = next_x

    def _advance_on_derivative(self, tau: np.ndarray, duration_s: float, substeps: int) -> None:
        """Classic RK4 on :meth:`derivative`, the stages combined in the compiled kernel's order."""
        step_s = duration_s / substeps
        x, derivative = self._x, self.derivative
        for _ in range(substeps):
            start = x.copy()
            k = derivative(start, tau)
            total = k.copy()
            k = derivative(start + (0.5 * step_s) * k, tau)
            total += 2.0 * k
            k = derivative(start + (0.5 * step_s) * k, tau)
            total += 2.0 * k
            k = derivative(start + step_s * k, tau)
            total += k
            x[:] = start + (step_s / 6.0) * total

    def _stage_matrices(self, step_s: float) -> None:
        """RK4 as linear maps of the work vector w = [x, u, a_1 .. a_4] for sub-step ``step_s``.

        With X_i the map w -> stage point x_i (X_1 picks x) and K_i = A X_i + B + E_i the map
        w -> slope k_i = A x_i + B u + E a_i, the classic tableau gives X_{i+1} = X_1 + c_{i+1} h K_i
        and x_new = X_1 + h (K_1 + 2 K_2 + 2 K_3 + K_4) / 6. Stage i reads only x, u and
        a_1 .. a_{i-1}, so its matrix Z X_i is cut to those columns.
        """
        n, size, width = self._n, 4 * self._n, self._w.size
        _, v_rows, _, theta_dot_rows = self._blocks
        pick_x = np.zeros((size, width))
        pick_x[:, :size] = np.eye(size)
        slopes = []
        stages = []
        point = pick_x
        for i, offset in enumerate(_STAGE_OFFSETS):
            if i:
                point = pick_x + offset * step_s * slopes[-1]
            columns = size + n + n * i  # x, u, a_1 .. a_i-1
            stages.append((self._z @ point[:, :columns], self._w[:columns], self._w[columns : columns + n]))
            slope = self._a @ point
            slope[theta_dot_rows, size : size + n] += np.eye(n)  # B u: u = tau / J enters theta''
            slope[v_rows, columns : columns + n] += np.eye(n)  # E a_i: q'' = a_i
            slopes.append(slope)
        self._result_matrix = pick_x + step_s * sum(weight * k for weight, k in zip(_WEIGHTS, slopes))
        self._stages = stages
        self._step_s = step_s

    def energy(self, state: PlantState | None = None) -> float:
        """Kinetic + gravitational + spring energy, J (conserved when D = 0, tau = 0)."""
        s = self.state if state is None else state
        kinetic = pin.computeKineticEnergy(self._model, self._data, s.q, s.v)
        potential = pin.computePotentialEnergy(self._model, self._data, s.q)
        motor = 0.5 * np.sum(self.robot.reflected_inertia_kg_m2 * s.theta_dot**2)
        spring = 0.5 * np.sum(self._k * (s.theta - s.q) ** 2)
        return float(kinetic + potential + motor + spring)


def compiled_step(
    robot: FlexibleJointRobot, friction: FrictionModel | None = None
) -> fjrc_kernel.FlexibleJointStep:
    """The compiled period of ``robot``: its Pinocchio model as plain arrays
    (``fjrc_sim.robot.model_arrays``) with K, D and 1 / J, and ``friction`` if it is not zero."""
    step = fjrc_kernel.FlexibleJointStep(
        **model_arrays(robot.model),
        stiffness_nm_per_rad=robot.stiffness_nm_per_rad,
        motor_damping_nm_s_per_rad=robot.motor_damping_nm_s_per_rad,
        inverse_inertia_per_kg_m2=1.0 / robot.reflected_inertia_kg_m2,
    )
    if friction is not None and not friction.is_zero:
        step.set_friction(**friction.kernel_arguments())
    return step

