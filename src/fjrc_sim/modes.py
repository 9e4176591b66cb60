"""Elastic resonances of the flexible-joint arm at a pose, and what they ask of the integrator.

Two sets of undamped modes (Hz), both from the symmetric generalised eigenproblem
``K_sys phi = w^2 M_sys phi`` at a fixed configuration q:

- locked-motor modes: motors held (theta fixed), links swinging on the joint springs,
  ``M(q) q'' + K q = 0``: the resonances a link-side servo feels (5-20 Hz for the lowest on
  arms of this size);
- free elastic modes of the coupled link-motor system,
  ``[[M, 0], [0, J]] x'' + [[K, -K], [-K, K]] x = 0`` with ``x = (q, theta)``: six zero
  (rigid, q = theta) modes and six elastic ones. Adding motor inertia can only lower
  frequencies, and the locked case is the limit J -> inf, so each free elastic mode is at or
  above the locked mode of the same rank.

The highest free angular frequency w_max bounds the explicit step: RK4 is stable for
w h < 2 sqrt(2) = 2.83 on an undamped oscillation, and on such a mode it loses amplitude at the rate
``-ln|R(i w h)| / h`` with ``|R(i y)|^2 = 1 - y^6/72 + y^8/576`` (``R`` is RK4's stability
polynomial): an added damping ratio of about ``y^5 / 144`` and a relative frequency error of
about ``-y^4 / 120``. :func:`rk4_substeps` turns a bound on that added damping into a number of
sub-steps.

Friction's stiff pole
---------------------
With the motor-side friction of :mod:`fjrc_sim.friction` the motor equation gains, per axis, a
real pole at about -(d tau_f / dw) / J: up to (Fs / w_eps) / J at theta' = 0, where the smooth
sign is steepest (9.3e3 /s on J2 for Fs = 225 Nm, w_eps = 1e-4 rad/s, J = 242 kg m^2). RK4 is
stable on a real pole for h |lambda| < 2.785, but a motor reverses through that steep region in
a fraction of a step when its net torque is large, and the step must follow the friction torque
turning over there; :func:`friction_substeps` takes the fewest sub-steps with
h max_i(slope_i / J_i) <= :data:`RK4_FRICTION_MAX_RATE_H`. The simulator uses the larger of that
count and the elastic one.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from fjrc_sim.robot import FlexibleJointRobot

TWO_PI = 2.0 * math.pi
# RK4 on y'' = -w^2 y is stable up to w h = 2 sqrt(2) ~ 2.83 (|R(iy)| = 1 there).
RK4_STABILITY_LIMIT_OMEGA_H = 2.0 * math.sqrt(2.0)
# Below w h = 1 RK4's added damping grows monotonically with w h and its frequency error
# stays under 1 %; nearer the stability limit the damping estimate falls back to zero
# (|R| returns to 1), which says nothing about accuracy.
RK4_ACCURATE_OMEGA_H = 1.0
# Bound on h max_i(slope_i / J_i) with friction. Over 1 s of torques that reverse every motor
# through theta' = 0 several times (amplitudes from 3 Fs to 15 % of the torque limits, typical
# friction: Fc 0.5-150 Nm, Fs = 1.5 Fc, w_eps = 1e-4 rad/s), the positions' error against 10 times
# as many sub-steps is at most 1.2e-7 rad at 0.3, 7.6e-7 rad at 0.5 and 2e-6 rad at 1.0; 0.3 keeps
# it well below the link encoder's 1.5e-6 rad resolution (tests/test_friction.py holds it to 1e-6).
RK4_FRICTION_MAX_RATE_H = 0.3


@dataclass(frozen=True)
class ElasticModes:
    """Undamped modes at one pose. Frequencies in Hz, ascending, each (6,)."""

    q_rad: np.ndarray
    locked_motor_hz: np.ndarray
    free_hz: np.ndarray

    @property
    def max_angular_frequency_rad_s(self) -> float:
        """Highest elastic angular frequency of the coupled system, rad/s (sets the step)."""
        return float(self.free_hz[-1] * TWO_PI)


def elastic_modes(robot: FlexibleJointRobot, q: np.ndarray) -> ElasticModes:
    """Locked-motor and free elastic modes of ``robot`` at configuration ``q`` (rad, (6,))."""
    q = np.asarray(q, dtype=float)
    n = q.size
    mass = robot.mass_matrix(q)
    stiffness = np.diag(robot.stiffness_nm_per_rad)
    locked = scipy.linalg.eigh(stiffness, mass, eigvals_only=True)
    system_mass = scipy.linalg.block_diag(mass, np.diag(robot.reflected_inertia_kg_m2))
    system_stiffness = np.block([[stiffness, -stiffness], [-stiffness, stiffness]])
    coupled = scipy.linalg.eigh(system_stiffness, system_mass, eigvals_only=True)
    # The lower half are the rigid modes q = theta: zero up to round-off.
    rigid, elastic = coupled[:n], coupled[n:]
    if np.max(np.abs(rigid)) > 1e-8 * elastic[-1]:
        raise ArithmeticError(f"expected {n} rigid modes, got eigenvalues {rigid}")
    return ElasticModes(
        q_rad=q.copy(),
        locked_motor_hz=np.sqrt(locked) / TWO_PI,
        free_hz=np.sqrt(elastic) / TWO_PI,
    )


def highest_angular_frequency(robot: FlexibleJointRobot, poses: Iterable[np.ndarray]) -> float:
    """Largest free elastic angular frequency over ``poses``, rad/s."""
    return max(elastic_modes(robot, q).max_angular_frequency_rad_s for q in poses)


def sample_poses(robot: FlexibleJointRobot, count: int, seed: int = 0) -> list[np.ndarray]:
    """``count`` configurations uniformly inside the joint limits (reproducible), rad."""
    rng = np.random.default_rng(seed)
    low, high = robot.lower_limit_rad, robot.upper_limit_rad
    return [rng.uniform(low, high) for _ in range(count)]


def rk4_added_damping_ratio(omega_h: float | np.ndarray) -> float | np.ndarray:
    """Damping ratio RK4 adds to an undamped oscillation sampled at ``omega_h`` = w h (rad).

    Exact: ``-ln|R(i w h)| / (w h)``; about ``(w h)^5 / 144`` for small w h.
    """
    y = np.asarray(omega_h, dtype=float)
    magnitude_squared = 1.0 - y**6 / 72.0 + y**8 / 576.0
    return -0.5 * np.log(magnitude_squared) / y


def rk4_substeps(max_angular_frequency_rad_s: float, period_s: float, max_added_damping_ratio: float) -> int:
    """Fewest RK4 sub-steps per ``period_s`` that add at most ``max_added_damping_ratio``
    to an undamped mode at ``max_angular_frequency_rad_s``, with w h <= 1."""
    if max_added_damping_ratio <= 0.0:
        raise ValueError(f"max_added_damping_ratio must be > 0, got {max_added_damping_ratio}")
    substeps = max(1, math.ceil(max_angular_frequency_rad_s * period_s / RK4_ACCURATE_OMEGA_H))
    while (
        rk4_added_damping_ratio(max_angular_frequency_rad_s * period_s / substeps) > max_added_damping_ratio
    ):
        substeps += 1
    return substeps


def friction_rate_per_s(max_slope_nm_s_per_rad: np.ndarray, reflected_inertia_kg_m2: np.ndarray) -> float:
    """max_i(slope_i / J_i), 1/s: the fastest friction pole of the motor equations (0 without friction)."""
    return float(np.max(np.asarray(max_slope_nm_s_per_rad) / np.asarray(reflected_inertia_kg_m2)))


def friction_substeps(rate_per_s: float, period_s: float) -> int:
    """Fewest RK4 sub-steps per ``period_s`` with h ``rate_per_s`` <= RK4_FRICTION_MAX_RATE_H (at least 1)."""
    return max(1, math.ceil(rate_per_s * period_s / RK4_FRICTION_MAX_RATE_H))


def format_modes(modes: ElasticModes, period_s: float | None = None, substeps: int | None = None) -> str:
    """Human-readable report for ``fjrc-sim --print-modes``."""
    w_max = modes.max_angular_frequency_rad_s
    lines = [
        "pose q [rad]:              " + " ".join(f"{v:+.3f}" for v in modes.q_rad),
        "locked-motor modes [Hz]:   " + " ".join(f"{v:7.2f}" for v in modes.locked_motor_hz),
        "free elastic modes [Hz]:   " + " ".join(f"{v:7.2f}" for v in modes.free_hz),
        f"highest angular frequency: {w_max:.1f} rad/s",
    ]
    if period_s is not None and substeps is not None:
        omega_h = w_max * period_s / substeps
        lines.append(
            f"RK4, {substeps} sub-steps of {period_s / substeps * 1e6:.1f} us: w_max h = {omega_h:.3f} "
            f"(stable below {RK4_STABILITY_LIMIT_OMEGA_H:.2f}), added damping ratio "
            f"{float(rk4_added_damping_ratio(omega_h)):.1e}"
        )
    return "\n".join(lines)
