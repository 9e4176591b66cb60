"""Closed loop without ROS: the true plant (RK4, 10 sub-steps) under each law at 1 kHz with a zero-order hold.

The loop is fjrc_controller.experiment.closed_loop in lockstep: the simulator core (its torque
saturation and divergence bounds) and the controller's supervisor (configured as the node is) with
the law under test.

The reference is 3 s of smooth joint motion at the real task's joint speeds (0.7-1.2 rad/s
peak), from rest to rest. ct_hinf runs with the gains of config/controller.yaml and a P of our own:
P = N_c W N_c with N_c = N^(q_0) and R = I, so that the robust gain (R^T R)^-1 N^^-1 P is W N_c at
q_0 (W in rad/s, the decay rate of s per joint): this reference leaves the certificate's region
(joint 4 moves 0.5 rad). The committed certificate itself is checked on the empty-gripper plant
with the linearised sampled loop of fjrc_controller.control.margins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from support.tolerances import (
    DESIRED_TORQUE_ROUNDINGS,
    coriolis_magnitudes,
    gamma,
    mass_matrix_magnitudes,
)

from fjrc_controller.control import margins
from fjrc_controller.control.gains import ControllerGains
from fjrc_controller.control.laws import CtHinfLaw, NominalDynamics, make_law
from fjrc_controller.experiment.closed_loop import ClosedLoop, LoopOptions
from fjrc_controller.synthesis import certificate as lmi
from fjrc_controller.synthesis import inputs as synthesis
from fjrc_controller.synthesis.l2_gain import disturbance, l2_gain_check
from fjrc_controller.trajectory.reference import SplineReference
from fjrc_msgs_bridge.parameters import ParameterReader, config_dir, load_parameter_files
from fjrc_sim.robot import FlexibleJointRobot

Q0 = np.array([0.0, 0.3, -0.3, 0.0, -1.2, 0.0])
ROBUST_BANDWIDTH_RAD_PER_S = np.array([5.0, 20.0, 5.0, 20.0, 20.0, 40.0])  # W of the interim P
CONTROL_PERIOD_S = 1e-3
SUBSTEPS = 10
SETTLE_S = 0.5  # errors are measured after this


def smooth_reference() -> SplineReference:
    """q_0 + a sin^4(pi t / T) out and back, plus a faster +-sin^4(2 pi t / T) on the reversed amplitudes."""
    duration = 3.0
    t = np.arange(0.0, duration + 0.025, 0.05)  # half a step: the end is in, one more is not
    amplitude = np.array([0.5, -0.35, 0.35, 0.5, 0.3, 0.6])
    fast = np.sin(2.0 * np.pi * t / duration)
    positions = (
        Q0
        + amplitude * np.sin(np.pi * t / duration)[:, None] ** 4
        + 0.3 * amplitude[::-1] * (fast**4 * np.sign(fast))[:, None]
    )
    return SplineReference(t, positions)


@dataclass
class Run:
    """What the tests read of a run of the offline closed loop, at the ticks (its state rows but the last)."""

    t: np.ndarray
    e: np.ndarray  # (T, 6) link error q_d - q
    q: np.ndarray
    v: np.ndarray
    s: np.ndarray | None
    s_dot: np.ndarray | None  # q'' - a_r, q'' from the plant's own dynamics at the tick's state
    tau_ro: np.ndarray | None
    diverged: bool
    tracking_lost_at_s: float | None  # the supervisor's tracking-error stop held the arm from then on

    def rms_per_joint(self) -> np.ndarray:
        if self.diverged:
            return np.full(6, np.inf)
        late = self.t >= SETTLE_S
        return np.sqrt(np.mean(self.e[late] ** 2, axis=0))

    def rms(self) -> float:
        """RMS over time of the joint-error norm, rad."""
        return float(np.sqrt(np.sum(self.rms_per_joint() ** 2)))


def run_law(law, plant: dict, reference: SplineReference, record_disturbance: bool = False) -> Run:
    """``law`` in the closed loop of fjrc_controller.experiment.closed_loop (lockstep, the simulator
    core with ``SUBSTEPS`` and the ``plant`` overrides, the configured supervisor), from rest at the
    reference's start, tracking it from t = 0 for its duration."""
    loop = ClosedLoop.from_files(
        law=law, initial_q_rad=reference.sample(0.0).q, sim_overrides={"substeps": SUBSTEPS, **plant}
    )
    assert loop.simulator.config.control_period_s == CONTROL_PERIOD_S
    run = loop.run(reference, LoopOptions(reference.duration_s, link_acceleration=record_disturbance))
    ticks = slice(0, run.summary.periods)
    disturbance = {"s": None, "s_dot": None, "tau_ro": None}
    if record_disturbance:
        internals = run.internals
        disturbance = {
            "s": internals["s"],
            "s_dot": run.link_acceleration - internals["a_r"],
            "tau_ro": internals["tau_ro"],
        }
    return Run(
        t=run.t[ticks],
        e=run.q_ref[ticks] - run.q[ticks],
        q=run.q[ticks],
        v=run.v[ticks],
        diverged=run.summary.diverged,
        tracking_lost_at_s=run.summary.tracking_lost_at_s,
        **disturbance,
    )


@pytest.fixture(scope="module")
def gains() -> ControllerGains:
    files = [config_dir() / "robot.yaml", config_dir() / "controller.yaml"]
    return ControllerGains.from_parameters(ParameterReader(load_parameter_files(files, "fjrc_controller")))


@pytest.fixture(scope="module")
def nominal(robot_description) -> FlexibleJointRobot:
    return FlexibleJointRobot.build(robot_description)


@pytest.fixture(scope="module")
def interim_certificate(nominal) -> tuple[np.ndarray, np.ndarray]:
    n_c = nominal.mass_matrix(Q0) + np.diag(nominal.reflected_inertia_kg_m2)
    return n_c @ np.diag(ROBUST_BANDWIDTH_RAD_PER_S) @ n_c, np.eye(6)


@pytest.fixture(scope="module")
def reference() -> SplineReference:
    return smooth_reference()


def ct_hinf(nominal, gains, interim_certificate) -> CtHinfLaw:
    return CtHinfLaw(nominal, gains.ct_hinf, gains.integral_limit_rad_s, *interim_certificate)


@pytest.fixture(scope="module")
def uncertain_runs(nominal, gains, interim_certificate, reference) -> dict[str, Run]:
    """Every law on the plant with +30 % link inertia and -30 % joint stiffness."""
    plant = {"plant.link_inertia_scale": 1.3, "plant.stiffness_scale": 0.7}
    laws = {"ct_hinf": ct_hinf(nominal, gains, interim_certificate)}
    for name in ("ct_rigid", "pd_gravity", "singular_perturbation"):
        laws[name] = make_law(gains.__class__(**{**gains.__dict__, "law": name}), nominal)
    runs = {
        name: run_law(law, plant, reference, record_disturbance=name == "ct_hinf")
        for name, law in laws.items()
    }
    for name, result in runs.items():
        lost_at = result.tracking_lost_at_s
        stop = "" if lost_at is None else f"; tracking lost at {lost_at:.3f} s"
        print(
            f"+30% inertia, -30% stiffness: {name:22s} RMS {result.rms():.3e} rad, "
            f"per joint {result.rms_per_joint()}{stop}"
        )
    return runs


def test_reference_moves_at_the_task_joint_speeds(reference):
    speeds = np.array([reference.sample(t).qd for t in np.linspace(0.0, reference.duration_s, 301)])
    assert 0.5 <= np.abs(speeds).max() <= 1.5


def test_nominal_plant_is_tracked_to_1e4_rad(nominal, gains, interim_certificate, reference):
    result = run_law(ct_hinf(nominal, gains, interim_certificate), {}, reference)
    print(f"nominal: ct_hinf RMS per joint {result.rms_per_joint()}")
    assert not result.diverged
    assert result.rms_per_joint().max() < 1e-4


def test_with_heavier_links_and_softer_joints_ct_hinf_beats_rigid_computed_torque_and_pd(uncertain_runs):
    ours = uncertain_runs["ct_hinf"]
    assert not ours.diverged
    assert ours.rms() < uncertain_runs["ct_rigid"].rms()
    assert ours.rms() < uncertain_runs["pd_gravity"].rms()


def test_l2_gain_claim_17_holds_on_the_uncertain_run(uncertain_runs, nominal, interim_certificate):
    """(15) holds along the run for gamma = 5, H = 10 I (checked), so (17) must: ratio <= 1."""
    p, r = interim_certificate
    gamma, h = 5.0, 10.0 * np.eye(6)
    run = uncertain_runs["ct_hinf"]
    dynamics = NominalDynamics(nominal)
    for q, v in zip(run.q[::25], run.v[::25]):
        n_hat = dynamics.inertia(q)
        b = np.linalg.inv(n_hat)
        a = -b @ (dynamics.coriolis(q, v) + np.diag(dynamics.D))
        hj = (
            p @ a + a.T @ p + gamma**-2 * p @ b @ b.T @ p - p @ b @ np.linalg.inv(r.T @ r) @ b.T @ p + h.T @ h
        )
        assert np.linalg.eigvalsh(0.5 * (hj + hj.T))[-1] <= 0.0
    w = disturbance(nominal, run.q, run.v, run.s, run.s_dot, run.tau_ro)
    check = l2_gain_check(run.t, run.s, w, run.tau_ro, p, gamma, h, r)
    print(f"L2 gain: ratio {check.ratio:.4f}, Int|z|^2 {check.z_energy:.3e}, Int|w|^2 {check.w_energy:.3e}")
    assert check.w_energy > 0.0 and check.z_energy > 0.0
    assert check.ratio <= 1.0


def test_disturbance_vanishes_without_mismatch_and_with_the_law_on_the_reference(nominal):
    """w = N^ s' + Cn^ s - tau_ro is zero when the nominal plant follows (11) with w = 0."""
    rng = np.random.default_rng(5)
    q = Q0 + 0.1 * rng.normal(size=(4, 6))
    v = rng.normal(size=(4, 6))
    s = 0.01 * rng.normal(size=(4, 6))
    tau_ro = rng.normal(size=(4, 6))
    dynamics = NominalDynamics(nominal)
    # s' from (11) with w = 0: N^ s' = -Cn^ s + tau_ro
    s_dot = np.array(
        [
            np.linalg.solve(
                dynamics.inertia(qk), -(dynamics.coriolis(qk, vk) + np.diag(dynamics.D)) @ sk + tk
            )
            for qk, vk, sk, tk in zip(q, v, s, tau_ro)
        ]
    )
    w = disturbance(nominal, q, v, s, s_dot, tau_ro)
    for k, (qk, vk, sk, sdk, tk) in enumerate(zip(q, v, s, s_dot, tau_ro)):
        # what rounding leaves of w = 0: the solve's backward error (gamma(3 n) |N^| |s'|), N^ and
        # C^ from Pinocchio's recursions computed twice (their world-frame terms), and the sum of w
        n_hat = np.abs(dynamics.inertia(qk))
        cn_hat = np.abs(dynamics.coriolis(qk, vk) + np.diag(dynamics.D))
        terms = n_hat @ np.abs(sdk) + cn_hat @ np.abs(sk) + np.abs(tk)
        world = mass_matrix_magnitudes(nominal.model, qk) @ np.abs(sdk)
        world += coriolis_magnitudes(nominal.model, qk, vk) @ np.abs(sk)
        bound = gamma(18) * n_hat @ np.abs(sdk) + 2.0 * gamma(DESIRED_TORQUE_ROUNDINGS) * world
        bound += gamma(9) * terms
        assert np.all(np.abs(w[k]) <= bound), (k, w[k], bound)


def test_committed_certificate_keeps_the_empty_gripper_plant_damped(robot_description, nominal, gains):
    """N^ carries the 165 kg payload: with none, the wrist's loop gain is 2-4x the design's. The loop
    linearised at rest (1 kHz, zero-order hold) keeps every oscillatory pole damped at the region's
    centre, two opposite corners and the reference's start. The R = I certificate (before the wrist's
    r_weight) with the gains of then: damping ratio 0.019, 0.030, -0.007 (unstable), 0.034 there."""
    params = load_parameter_files(synthesis.default_parameter_files(), synthesis.NODE_NAME)
    inputs, config = synthesis.resolve_inputs(params)
    certificate = lmi.load_certificate(config.certificate_path, inputs.hash)
    region = inputs.region
    simulator = load_parameter_files([config_dir() / "simulator.yaml"], "fjrc_sim")
    start = np.array(simulator["initial_q_rad"], dtype=float)
    empty = FlexibleJointRobot.build(robot_description, payload_mass_kg=0.0)
    for where, q in {
        "region centre": region.centre_rad,
        "reference start": start,
        "region corner q_min": region.q_min_rad,
        "region corner q_max": region.q_max_rad,
    }.items():
        feedback = margins.law_feedback("ct_hinf", gains, nominal, q, certificate.P, certificate.R)
        loop = margins.closed_loop(empty, feedback, q, CONTROL_PERIOD_S)
        radius, damping = margins.pole_summary(loop, CONTROL_PERIOD_S)
        print(f"payload 0 kg, {where}: spectral radius {radius:.4f}, smallest damping ratio {damping:.3f}")
        assert radius < 1.0, where
        assert damping >= 0.05, where
