"""The sampled linearised loop of fjrc_controller.control.margins against the same loop stepped by hand:
plant discretised with a zero-order hold, the law's feedback, commands delayed per axis, velocities
estimated by a backward difference and a first-order low-pass, as the module docstring defines them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from fjrc_controller.control import margins
from fjrc_controller.control.gains import ControllerGains
from fjrc_controller.experiment.closed_loop import controller_parameters
from fjrc_msgs_bridge.parameters import ParameterReader
from fjrc_sim.robot import FlexibleJointRobot, RobotDescription

PERIOD_S = 0.001
Q = np.array([-0.26, 0.36, -0.13, 0.0, -1.08, 0.26])


@pytest.fixture(scope="module")
def setup():
    read = ParameterReader(controller_parameters(), "fjrc_controller")
    nominal = FlexibleJointRobot.build(RobotDescription.from_parameters(read))
    return nominal, ControllerGains.from_parameters(read)


def stepped(plant, feedback, q, steps, x0, delays, cutoff_hz, link_cutoff_hz=None):
    """x_k for k = 0..steps, the loop run one period at a time."""
    n = q.size
    a, b = margins.plant_matrices(plant, q)
    block = expm(np.block([[a, b], [np.zeros((n, 5 * n))]]) * PERIOD_S)
    ad, bd = block[: 4 * n, : 4 * n], block[: 4 * n, 4 * n :]
    fx, fz = feedback
    x, z = x0.copy(), np.zeros(n)
    past = [np.zeros(n) for _ in range(int(max(delays)))]  # u_{k-1}, u_{k-2}, ...
    p_prev = np.concatenate([x[:n], x[2 * n : 3 * n]])
    y = np.zeros(2 * n)
    a_filter = None if cutoff_hz is None else 1.0 - math.exp(-2 * math.pi * cutoff_hz * PERIOD_S)
    b_filter = None
    if link_cutoff_hz is not None:  # per axis, 0: that axis unfiltered
        cutoffs = np.broadcast_to(np.asarray(link_cutoff_hz, dtype=float), (n,))
        b_filter = np.where(cutoffs > 0, 1.0 - np.exp(-2 * np.pi * cutoffs * PERIOD_S), 1.0)
    w = np.zeros(n)
    out = [x.copy()]
    for _ in range(steps):
        z = z - PERIOD_S * x[:n]
        if a_filter is None:
            measured = x
        else:
            p = np.concatenate([x[:n], x[2 * n : 3 * n]])
            y = y + a_filter * ((p - p_prev) / PERIOD_S - y)
            p_prev = p
            measured = np.concatenate([x[:n], y[:n], x[2 * n : 3 * n], y[n:]])
        if b_filter is not None:
            w = w + b_filter * (measured[n : 2 * n] - w)
            measured = np.concatenate([measured[:n], w, measured[2 * n :]])
        u = fx @ measured + fz @ z
        applied = np.array([u[i] if d == 0 else past[d - 1][i] for i, d in enumerate(delays)])
        past = [u] + past[:-1] if past else []
        x = ad @ x + bd @ applied
        out.append(x.copy())
    return np.array(out)


@pytest.mark.parametrize(
    "law, delays, cutoff_hz, link_cutoff_hz",
    [
        ("ct_hinf_scheduled", [0] * 6, None, None),
        ("ct_hinf_scheduled", [1] * 6, 500.0, 100.0),
        ("singular_perturbation", [0, 2, 1, 0, 3, 1], 250.0, None),
        ("ct_rigid", [1] * 6, None, 50.0),
        ("ct_hinf_scheduled", [1] * 6, 500.0, [100.0, 100.0, 100.0, 0.0, 25.0, 25.0]),
        ("pd_gravity", [2] * 6, None, None),
    ],
)
def test_the_sampled_loop_is_the_loop_stepped_by_hand(setup, law, delays, cutoff_hz, link_cutoff_hz):
    """50 periods from a displaced state: the transition matrix's powers against the stepped loop.
    Both are the same sums of the same products in a different order: each period's product errs by
    at most about n eps |M| |state| (n terms per row), and errors carried from earlier periods grow
    no faster than the states do, so after k periods the difference stays below
    k n eps ||M||_inf max|state|."""
    nominal, gains = setup
    plant = FlexibleJointRobot.build(nominal.description, payload_mass_kg=100.0)
    feedback = margins.law_feedback(law, gains, nominal, Q)
    matrix = margins.closed_loop(plant, feedback, Q, PERIOD_S, 1.0, delays, cutoff_hz, link_cutoff_hz)
    rng = np.random.default_rng(1)
    x0 = np.concatenate([rng.normal(0, 1e-3, 6), rng.normal(0, 1e-2, 6), rng.normal(0, 1e-3, 12)])
    x0[2 * 6 : 3 * 6] = x0[:6] + rng.normal(0, 1e-5, 6)  # springs nearly at rest: a small deflection
    reference = stepped(plant, feedback, Q, 50, x0, delays, cutoff_hz, link_cutoff_hz)
    state = np.zeros(matrix.shape[0])
    state[:24] = x0
    if cutoff_hz is not None:  # p_{-1} = p_0 and y_{-1} = 0, as the stepped loop starts
        offset = 24 + (6 if np.any(feedback[1]) else 0)
        state[offset : offset + 12] = np.concatenate([x0[:6], x0[12:18]])
    rows = [state[:24].copy()]
    for _ in range(50):
        state = matrix @ state
        rows.append(state[:24].copy())
    rows = np.array(rows)
    bound = 50 * matrix.shape[0] * np.finfo(float).eps * np.abs(matrix).sum(axis=1).max()
    np.testing.assert_allclose(rows, reference, rtol=0, atol=bound * np.abs(reference).max())
    assert np.abs(reference[-1] - reference[0]).max() > 1e-6  # the loop moved: the comparison means something


def test_delay_and_velocity_estimate_cost_stability_as_the_loop_says(setup):
    """pd_gravity with its ideal-condition gains: stable without delay, unstable with one period on
    every axis: its delay margin is 0. One axis delayed alone gives a margin of at least that."""
    nominal, gains = setup
    configurations = [Q]

    def feedback(q):
        return margins.law_feedback("pd_gravity", gains, nominal, q)

    assert margins.is_stable(nominal, feedback, configurations, PERIOD_S)
    assert not margins.is_stable(nominal, feedback, configurations, PERIOD_S, delay_periods=1)
    assert margins.delay_margin(nominal, feedback, configurations, PERIOD_S) == 0
    per_axis = [
        margins.delay_margin(nominal, feedback, configurations, PERIOD_S, axis=i, most_periods=3)
        for i in range(6)
    ]
    assert min(per_axis) >= 0


def test_bad_delays_and_cutoffs_are_refused(setup):
    nominal, gains = setup
    feedback = margins.law_feedback("pd_gravity", gains, nominal, Q)
    with pytest.raises(ValueError, match="delay_periods"):
        margins.closed_loop(nominal, feedback, Q, PERIOD_S, delay_periods=-1)
    with pytest.raises(ValueError, match="delay_periods"):
        margins.closed_loop(nominal, feedback, Q, PERIOD_S, delay_periods=[1.5] * 6)
    with pytest.raises(ValueError, match="velocity_cutoff_hz"):
        margins.closed_loop(nominal, feedback, Q, PERIOD_S, velocity_cutoff_hz=0.0)
    with pytest.raises(ValueError, match="law must be one of"):
        margins.law_feedback("pid", gains, nominal, Q)
