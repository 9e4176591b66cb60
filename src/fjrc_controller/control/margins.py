"""The closed loop linearised at rest and sampled at the control period: stability, gain and delay margins.

What the built-in laws' gains are checked and tuned with (``scripts/tune_gains.py``,
``scripts/search_gains.py``), and where the delay margins of ``docs/design.md`` come from. Plant:
link, motor and spring linearised about rest at q (springs wound by gravity, the gravity gradient
kept), discretised exactly with a zero-order hold over the period. Law: the feedback of each
built-in law about a still reference at q (the link-error integral as the law computes it).

A loop may carry what a real implementation has between the plant and the law:

- ``delay_periods``: the command computed from the state at t_k drives the period from t_{k+d}
  (per axis, one number or 6): a realtime loop's latency, or the simulator's
  ``actuation_delay_periods``.
- ``velocity_cutoff_hz``: the law sees velocities as a drive estimates them (``fjrc_sim.sensors``):
  the backward difference of positions over the period through a first-order low-pass,
  y_k = y_{k-1} + a ((p_k - p_{k-1}) / T - y_{k-1}), a = 1 - exp(-2 pi f_c T), on both the link
  and the motor velocities. Quantization and noise are not linear and are left out.
- ``link_velocity_cutoff_hz``: the controller's own first-order low-pass on the link velocity it is
  given (the supervisor's ``link_velocity_cutoff_hz``, per axis, 0 = none), after the drive's estimate.

State of the sampled loop: [x_k (24), z_{k-1} (6, laws with an integral), p_{k-1}, y_{k-1} (12 + 12,
with a velocity estimate), w_{k-1} (6, with the link velocity filter), u_{k-1} .. u_{k-D} (6 D, D the
largest delay)]. Stable iff its spectral radius is below 1. Friction is not in it: it is a
disturbance the loop rejects, measured by runs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import pinocchio as pin
from scipy.linalg import expm

from fjrc_controller.control.gains import ControllerGains
from fjrc_sim.robot import FlexibleJointRobot

# laws law_feedback linearises (ct_hinf_scheduled: ct_hinf with robust_term scheduled)
LINEARISED_LAWS = ("ct_hinf", "ct_hinf_scheduled", "ct_rigid", "pd_gravity", "singular_perturbation")
Feedback = tuple[np.ndarray, np.ndarray]  # (F_x (n, 4n), F_z (n, n)): dtau = F_x x + F_z z


def plant_matrices(robot: FlexibleJointRobot, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x = [dq, dq', dtheta, dtheta'] about rest at q (springs wound by gravity), input dtau."""
    n = q.size
    m_inv = np.linalg.inv(robot.mass_matrix(q))
    k, j, d = robot.stiffness_nm_per_rad, robot.reflected_inertia_kg_m2, robot.motor_damping_nm_s_per_rad
    gravity_gradient = pin.computeGeneralizedGravityDerivatives(robot.model, robot.data, q)
    a = np.zeros((4 * n, 4 * n))
    a[:n, n : 2 * n] = np.eye(n)
    a[n : 2 * n, :n] = -m_inv @ (np.diag(k) + gravity_gradient)
    a[n : 2 * n, 2 * n : 3 * n] = m_inv @ np.diag(k)
    a[2 * n : 3 * n, 3 * n :] = np.eye(n)
    a[3 * n :, :n] = np.diag(k / j)
    a[3 * n :, 2 * n : 3 * n] = -np.diag(k / j)
    a[3 * n :, 3 * n :] = -np.diag(d / j)
    b = np.zeros((4 * n, n))
    b[3 * n :] = np.diag(1.0 / j)
    return a, b


def law_feedback(
    name: str, gains: ControllerGains, nominal: FlexibleJointRobot, q: np.ndarray, p=None, r=None
) -> Feedback:
    """dtau = F_x x + F_z z at rest on a still reference q (z = Int(e) after this tick's update).
    ``p``, ``r``: the certificate's P and R (ct_hinf only)."""
    if name not in LINEARISED_LAWS:
        raise ValueError(f"law must be one of {LINEARISED_LAWS}, got {name!r}")
    n = q.size
    j, d = nominal.reflected_inertia_kg_m2, nominal.motor_damping_nm_s_per_rad
    n_hat = nominal.mass_matrix(q) + np.diag(j)
    gravity_gradient = pin.computeGeneralizedGravityDerivatives(nominal.model, nominal.data, q)
    fq, fv, ft, ftd, fz = (np.zeros((n, n)) for _ in range(5))
    if name == "pd_gravity":
        ft -= np.diag(gains.pd_gravity.stiffness_nm_per_rad)
        ftd -= np.diag(gains.pd_gravity.damping_nm_s_per_rad)
    else:
        if name.startswith("ct_hinf"):
            link = gains.ct_hinf.link
            if name == "ct_hinf_scheduled":
                robust = np.diag(gains.ct_hinf.scheduled_bandwidth_rad_per_s) @ n_hat
            else:
                if p is None or r is None:
                    raise ValueError("ct_hinf needs the certificate's P and R")
                robust = np.linalg.inv(r.T @ r) @ np.linalg.solve(n_hat, p)
        else:
            rigid = gains.ct_rigid if name == "ct_rigid" else gains.singular_perturbation.rigid
            link, robust = rigid.link, np.diag(rigid.s_gain_nm_s_per_rad)
        l1, l2 = np.diag(link.lambda1_per_s), np.diag(link.lambda2_per_s2)
        # N^ a_r + D^ v_r + G^' dq - k s with a_r = -L1 dq' - L2 dq, v_r = -L1 dq + L2 z,
        # s = dq' + L1 dq - L2 z
        fq += -n_hat @ l2 - np.diag(d) @ l1 + gravity_gradient - robust @ l1
        fv += -n_hat @ l1 - robust
        fz += np.diag(d) @ l2 + robust @ l2
        if name.startswith("ct_hinf"):  # K^-1 J^ Kd e_r' + K^-1 D^ Kp e_r with e_r = -K^ (dtheta - dq)
            kd, kp = gains.ct_hinf.elastic_kd_per_s, gains.ct_hinf.elastic_kp_per_s
            ftd -= np.diag(j * kd)
            fv += np.diag(j * kd)
            ft -= np.diag(d * kp)
            fq += np.diag(d * kp)
        if name == "singular_perturbation":
            kf = gains.singular_perturbation.fast_damping_nm_s_per_rad
            fv += np.diag(kf)
            ftd -= np.diag(kf)
    # the law uses K^ only through h = K^ (theta - q), which cancels in e_r's K^-1 factors
    return np.hstack([fq, fv, ft, ftd]), fz


def _per_axis_delay(delay_periods: int | Sequence[int], n: int) -> np.ndarray:
    delays = np.broadcast_to(np.asarray(delay_periods), (n,)).astype(int)
    if np.any(delays < 0) or not np.array_equal(delays, np.asarray(np.broadcast_to(delay_periods, (n,)))):
        raise ValueError(f"delay_periods must be whole numbers >= 0, got {delay_periods!r}")
    return delays


def closed_loop(
    plant: FlexibleJointRobot,
    feedback: Feedback,
    q: np.ndarray,
    period_s: float,
    loop_gain: float = 1.0,
    delay_periods: int | Sequence[int] = 0,
    velocity_cutoff_hz: float | None = None,
    link_velocity_cutoff_hz: float | Sequence[float] | None = None,
) -> np.ndarray:
    """The sampled loop's transition matrix (module docstring): ``feedback`` scaled by
    ``loop_gain``, commands ``delay_periods`` late (per axis), velocities exact or estimated, the
    link velocity through the controller's own low-pass or not."""
    n = q.size
    a, b = plant_matrices(plant, q)
    block = expm(np.block([[a, b], [np.zeros((n, 5 * n))]]) * period_s)
    ad, bd = block[: 4 * n, : 4 * n], block[: 4 * n, 4 * n :]
    fx, fz = (loop_gain * f for f in feedback)
    delays = _per_axis_delay(delay_periods, n)
    depth = int(delays.max())
    has_integral = bool(np.any(fz))
    filtered = velocity_cutoff_hz is not None
    if filtered and not (math.isfinite(velocity_cutoff_hz) and velocity_cutoff_hz > 0.0):
        raise ValueError(f"velocity_cutoff_hz must be > 0, got {velocity_cutoff_hz}")
    sizes = {"x": 4 * n, "z": n if has_integral else 0, "p": 2 * n if filtered else 0}
    sizes["y"] = sizes["p"]
    link_filtered = link_velocity_cutoff_hz is not None
    if link_filtered:  # per axis (or one number), 0 = that axis unfiltered
        link_cutoffs = np.broadcast_to(np.asarray(link_velocity_cutoff_hz, dtype=float), (n,))
        valid = np.all(np.isfinite(link_cutoffs)) and np.all(link_cutoffs >= 0.0)
        if not (valid and np.any(link_cutoffs > 0.0)):
            raise ValueError(
                f"link_velocity_cutoff_hz must be >= 0 and not all 0, got {link_velocity_cutoff_hz}"
            )
    sizes["w"] = n if link_filtered else 0
    sizes["u"] = n * depth
    offsets, total = {}, 0
    for key, size in sizes.items():
        offsets[key], total = total, total + size

    def pick(key: str, rows: slice | None = None) -> np.ndarray:
        """The map c_k -> that block of c_k."""
        out = np.zeros((sizes[key], total))
        out[:, offsets[key] : offsets[key] + sizes[key]] = np.eye(sizes[key])
        return out if rows is None else out[rows]

    x = pick("x")
    positions = np.vstack([x[:n], x[2 * n : 3 * n]])  # [q, theta]
    # z_k = z_{k-1} + dt e_k, e = -dq
    z_now = pick("z") - period_s * x[:n] if has_integral else np.zeros((0, total))
    if filtered:
        gain = 1.0 - math.exp(-2.0 * math.pi * velocity_cutoff_hz * period_s)
        y_now = (1.0 - gain) * pick("y") + (gain / period_s) * (positions - pick("p"))
        measured = np.vstack([x[:n], y_now[:n], x[2 * n : 3 * n], y_now[n:]])
    else:
        measured = x
    if link_filtered:  # w_k = w_{k-1} + b (v_k - w_{k-1}) on the link velocity the law would get
        gain = np.where(link_cutoffs > 0.0, 1.0 - np.exp(-2.0 * np.pi * link_cutoffs * period_s), 1.0)
        w_now = (1.0 - gain)[:, None] * pick("w") + gain[:, None] * measured[n : 2 * n]
        measured = np.vstack([measured[:n], w_now, measured[2 * n :]])
    u_now = fx @ measured + (fz @ z_now if has_integral else 0.0)
    applied = np.zeros((n, total))
    for axis, delay in enumerate(delays):
        if delay == 0:
            applied[axis] = u_now[axis]
        else:  # u_{k-d}: the (d-1)-th stored command
            applied[axis] = pick("u")[(delay - 1) * n + axis]
    rows = [ad @ x + bd @ applied]
    if has_integral:
        rows.append(z_now)
    if filtered:
        rows += [positions, y_now]
    if link_filtered:
        rows.append(w_now)
    if depth:
        rows += [u_now, pick("u")[: n * (depth - 1)]]
    return np.vstack(rows)


def pole_summary(matrix: np.ndarray, period_s: float) -> tuple[float, float]:
    """(spectral radius, smallest damping ratio of the oscillatory poles, from s = log(z) / T)."""
    z = np.linalg.eigvals(matrix)
    with np.errstate(divide="ignore", invalid="ignore"):  # the delay and filter states' poles at z = 0
        s = np.log(z.astype(complex)) / period_s
    oscillatory = np.abs(s.imag) > 1.0
    zeta = -s.real[oscillatory] / np.abs(s[oscillatory])
    return float(np.abs(z).max()), float(zeta.min()) if zeta.size else 1.0


def is_stable(
    plant: FlexibleJointRobot,
    feedback_at: Callable[[np.ndarray], Feedback],
    configurations: Sequence[np.ndarray],
    period_s: float,
    **loop,
) -> bool:
    """Spectral radius below 1 at every configuration (``loop``: closed_loop's keywords)."""
    return all(
        pole_summary(closed_loop(plant, feedback_at(q), q, period_s, **loop), period_s)[0] < 1.0
        for q in configurations
    )


def gain_margin(
    plant, feedback_at, configurations, period_s: float, delay_periods=0, velocity_cutoff_hz=None
) -> float:
    """The largest factor on the whole feedback (1 to 8, 0 if unstable at 1) that keeps the loop stable."""

    def stable(factor: float) -> bool:
        return is_stable(
            plant,
            feedback_at,
            configurations,
            period_s,
            loop_gain=factor,
            delay_periods=delay_periods,
            velocity_cutoff_hz=velocity_cutoff_hz,
        )

    low, high = 1.0, 8.0
    if not stable(low):
        return 0.0
    if stable(high):
        return high
    for _ in range(12):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if stable(middle) else (low, middle)
    return low


def delay_margin(
    plant: FlexibleJointRobot,
    feedback_at: Callable[[np.ndarray], Feedback],
    configurations: Sequence[np.ndarray],
    period_s: float,
    axis: int | None = None,
    most_periods: int = 10,
    velocity_cutoff_hz: float | None = None,
    link_velocity_cutoff_hz: float | None = None,
) -> int:
    """The largest whole delay in periods (0 .. ``most_periods``) up to which the loop stays stable
    for every smaller delay: on every axis (``axis`` None) or on that one axis, the others on time.
    -1 if the loop is unstable even without delay."""
    n = plant.model.nv
    margin = -1
    for delay in range(most_periods + 1):
        delays = np.full(n, delay) if axis is None else np.where(np.arange(n) == axis, delay, 0)
        if not is_stable(
            plant,
            feedback_at,
            configurations,
            period_s,
            delay_periods=delays,
            velocity_cutoff_hz=velocity_cutoff_hz,
            link_velocity_cutoff_hz=link_velocity_cutoff_hz,
        ):
            break
        margin = delay
    return margin
