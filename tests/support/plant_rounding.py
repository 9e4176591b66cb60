"""Rounding bounds for runs of the flexible-joint plant (fjrc_sim.plant), from
tests/support/tolerances.py's model of rounding: how far a computed run may be from the exact
run of the same RK4 steps, or, for an arm at rest, from standing still.

A period's own rounding e (per entry of x = (q, v, theta, theta')), sub-step by sub-step: the
update x + h (k1 + 2 k2 + 2 k3 + k4) / 6 (gamma(16) of |x| + h times the stages' magnitudes: the
matrix form's products with its stage matrices take up to 16 roundings a term), and h times the
stages' errors: each stage's own, the link's ABA (M^-1 times its force terms: the spring
K (|theta| + |q|) and Pinocchio's recursion magnitudes, world frame) and the motor's
((|tau| + D |theta'| + K (|theta| + |q|)) / J, 5 roundings, and the command's own error / J),
plus the earlier stages' errors and the stage point's rounding carried into it by |df/dx| (central
differences of the right-hand side). Each sub-step's error is carried to the period's end by the
remaining sub-steps' Jacobian (central differences of the plant's own step).

Over periods, errors are carried the same way: |x_p - exact_p| <= sum_{k < p} |Phi_{p-1} ..
Phi_{k+1}| e_k, Phi_k the Jacobian of period k (to first order: the deviations are far too small
for the dynamics' curvature to matter).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from fjrc_sim.friction import FrictionModel
from fjrc_sim.plant import FlexibleJointPlant, PlantState, compiled_step
from fjrc_sim.robot import FlexibleJointRobot
from fjrc_sim.simulator import Simulator
from support.tolerances import DESIRED_TORQUE_ROUNDINGS, gamma, rigid_body_magnitudes

_STEPS: dict[tuple[int, int], tuple] = {}


def advanced(
    robot: FlexibleJointRobot,
    x: np.ndarray,
    tau: np.ndarray,
    duration_s: float,
    substeps: int,
    friction: FrictionModel | None = None,
):
    """x advanced by ``duration_s`` under ``tau``: the compiled step (the same RK4), on a copy."""
    key = (id(robot), id(friction))
    if key not in _STEPS:  # the robot and the friction kept: their ids stay their own
        _STEPS[key] = (robot, friction, compiled_step(robot, friction))
    y = np.array(x, dtype=float)
    _STEPS[key][2].advance(y, np.ascontiguousarray(tau, dtype=float), duration_s, substeps)
    return y


def friction_rounding(model: FrictionModel, w: np.ndarray) -> np.ndarray:
    """A bound on the rounding of tau_f(w) (Nm, (6,)): 32 roundings on each term, exp's argument
    error carried by its slope."""
    ratio = w / model.stribeck_velocity_rad_s
    stribeck = (model.static_nm - model.coulomb_nm) * np.exp(-(ratio * ratio))
    sign = np.abs(np.tanh(w / model.sign_velocity_rad_s))
    viscous = model.viscous_nm_s_per_rad * np.abs(w)
    return gamma(32) * ((model.coulomb_nm + stribeck * (1.0 + ratio * ratio)) * sign + viscous)


def jacobian(step: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> np.ndarray:
    """d step(x) / dx by central differences (steps of 1e-6 of each entry's size, at least 1e-6)."""
    columns = []
    for j in range(x.size):
        dx = np.zeros_like(x)
        dx[j] = 1e-6 * max(1.0, abs(x[j]))
        columns.append((step(x + dx) - step(x - dx)) / (2.0 * dx[j]))
    return np.array(columns).T


def period_rounding(
    robot: FlexibleJointRobot,
    x: np.ndarray,
    tau: np.ndarray,
    period_s: float,
    substeps: int,
    torque_error: np.ndarray | float = 0.0,
    friction: FrictionModel | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(e, Phi): the rounding e (24,) of one period from x under tau (module docstring), and the
    period's Jacobian Phi (24, 24), the sub-step's to the power of the sub-steps (taken at x: the
    state moves little within a period). With ``friction`` the plant's derivative and slopes include
    tau_f, and the motor's own error its magnitude (one more rounding) and its rounding."""
    n = robot.model.nv
    h = period_s / substeps
    k, d, j = robot.stiffness_nm_per_rad, robot.motor_damping_nm_s_per_rad, robot.reflected_inertia_kg_m2
    step = jacobian(lambda z: advanced(robot, z, tau, h, 1, friction), x)
    reference = FlexibleJointPlant(robot, PlantState.from_vector(x), "numpy", friction)
    slope = np.abs(jacobian(lambda z: reference.derivative(z, tau), x))  # |df/dx|, taken at x
    error = np.zeros(4 * n)
    for _ in range(substeps):
        y = reference.state_vector.copy()
        stages, point = [], y
        for weight in (0.5, 0.5, 1.0, None):
            stages.append(reference.derivative(point, tau))
            if weight is not None:
                point = y + weight * h * stages[-1]
        magnitude = sum(w * np.abs(stage) for w, stage in zip((1, 2, 2, 1), stages)) / 6
        q, v, theta, theta_dot = np.split(np.abs(y), 4)
        spring = k * (theta + q)
        forces = spring + rigid_body_magnitudes(robot.model, y[:n], v, stages[0][n : 2 * n])
        inverse = np.abs(np.linalg.inv(robot.mass_matrix(y[:n])))
        link = inverse @ (gamma(DESIRED_TORQUE_ROUNDINGS) * forces)
        if friction is None:
            motor = (gamma(5) * (np.abs(tau) + d * theta_dot + spring) + torque_error) / j
        else:
            w = y[3 * n :]
            tau_f = np.abs(friction.torque(w))
            motor = gamma(6) * (np.abs(tau) + d * theta_dot + spring + tau_f) + friction_rounding(friction, w)
            motor = (motor + torque_error) / j
        own = np.concatenate((np.zeros(n), link, np.zeros(n), motor))
        # each stage's error: its own, and the previous stage's error and the stage point's
        # rounding (y + c h k, 2 roundings) through |df/dx|
        stage_errors = [own]
        for weight, stage in zip((0.5, 0.5, 1.0), stages):
            rounded = gamma(2) * (np.abs(y) + weight * h * np.abs(stage))
            stage_errors.append(own + slope @ (weight * h * stage_errors[-1] + rounded))
        local = gamma(16) * (np.abs(y) + h * magnitude)
        local += h * sum(w * e for w, e in zip((1, 2, 2, 1), stage_errors)) / 6
        error = np.abs(step) @ error + local
        reference.advance(tau, h, 1)
    return error, np.linalg.matrix_power(step, substeps)


def carried(jacobians: list[np.ndarray], errors: list[np.ndarray]) -> np.ndarray:
    """(N, 24): D_p = sum_{k <= p} |Phi_p .. Phi_{k+1}| e_k, the bound at the end of each period p."""
    size = errors[0].size
    products = np.empty((0, size, size))
    bounds = []
    for p, (phi, error) in enumerate(zip(jacobians, errors)):
        products = np.concatenate((phi @ products, np.eye(size)[None]))
        bounds.append(np.einsum("kij,kj->i", np.abs(products), np.array(errors[: p + 1])))
    return np.array(bounds)


def rest_drift_bound(
    robot: FlexibleJointRobot,
    start: PlantState,
    torque: Callable[[np.ndarray], np.ndarray],
    periods: int,
    period_s: float,
    substeps: int,
    torque_error: np.ndarray,
) -> np.ndarray:
    """(24,): how far the plant started at rest at ``start`` and commanded ``torque(x)`` each
    period may move in ``periods`` periods, per entry of x, where in exact arithmetic it would
    stay; ``torque_error`` (6,) bounds the command's own rounding.

    Each period's rounding (period_rounding at the start: the state does not move), doubled for
    the start's own imbalance (theta = q + G / K and the command are rounded: a forcing of the
    size of the accelerations' errors), carried by the closed loop's period Jacobian: under a
    constant torque some of its modes are unstable (gravity pulls a deviation further)."""
    x0 = start.as_vector()
    error, _ = period_rounding(robot, x0, torque(x0), period_s, substeps, torque_error)
    phi = jacobian(lambda x: advanced(robot, x, torque(x), period_s, substeps), x0)
    drift, power = np.zeros(x0.size), np.eye(x0.size)
    for _ in range(periods):
        drift += np.abs(power) @ (2.0 * error)
        power = phi @ power
    return drift


def gravity_command(robot: FlexibleJointRobot, q: np.ndarray) -> tuple[Callable, np.ndarray]:
    """The command tau = G(q) of each state (a gravity-compensating controller's answer) as a
    function of x = (q, v, theta, theta'), and its rounding near q (Pinocchio's recursion)."""
    n = robot.model.nv
    error = gamma(DESIRED_TORQUE_ROUNDINGS) * rigid_body_magnitudes(robot.model, q, np.zeros(n), np.zeros(n))
    return (lambda x: robot.gravity(x[:n])), error


def hold_command(simulator: Simulator, q: np.ndarray, held: np.ndarray) -> tuple[Callable, np.ndarray]:
    """The simulator's hold, tau_hold = G(q) + J (w_h^2 (theta_hold - theta) - 2 zeta_h w_h theta')
    (fjrc_sim.simulator), as a function of x = (q, v, theta, theta'), and its rounding near q at
    rest: G's, and 4 operations on G and the spring terms."""
    n = simulator.robot.model.nv
    gains = simulator.config.hold
    w = 2 * math.pi * gains.bandwidth_hz
    stiffness = simulator.robot.reflected_inertia_kg_m2 * w**2
    damping = simulator.robot.reflected_inertia_kg_m2 * 2 * gains.damping_ratio * w
    gravity, error = gravity_command(simulator.robot, q)
    error = error + gamma(4) * (np.abs(simulator.robot.gravity(q)) + 2.0 * stiffness * np.abs(held))
    return (lambda x: gravity(x) + stiffness * (held - x[2 * n : 3 * n]) - damping * x[3 * n :]), error


def simulator_rest_bound(simulator: Simulator, command: str, periods: int | None = None) -> np.ndarray:
    """rest_drift_bound for ``simulator``'s plant from its initial rest over ``periods`` (default:
    those it has run), commanded tau = G(q) of each state (``"gravity"``, a gravity-compensating
    controller's answers) or held by itself (``"hold"``, its motors held where they started)."""
    q0 = simulator.config.initial_q_rad
    start = FlexibleJointPlant.at_rest(simulator.robot, q0).state
    if command == "gravity":
        torque, error = gravity_command(simulator.robot, q0)
    else:
        torque, error = hold_command(simulator, q0, start.theta)
    periods = simulator.step_count if periods is None else periods
    period_s = simulator.config.control_period_ns * 1e-9  # as the simulator computes it
    substeps = simulator.integrator.substeps
    return rest_drift_bound(simulator.robot, start, torque, periods, period_s, substeps, error)
