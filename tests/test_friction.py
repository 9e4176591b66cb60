"""Motor-side friction (fjrc_sim.friction) in the plant: the torque against its formula, the energy
it takes out, compiled against numpy, the RK4 sub-steps it asks for and their accuracy, its
parameters, and that a plant without friction is the same computation as before friction existed.

The friction is the typical one of config/conditions/practical.yaml: Fc = [30, 150, 75, 3, 3, 0.5]
Nm, Fs = 1.5 Fc, ws = 0.05 rad/s, Fv = 0.05 D, w_eps = 1e-4 rad/s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.plant_rounding import jacobian, period_rounding
from support.tolerances import gamma

from fjrc_msgs_bridge.parameters import ParameterError
from fjrc_sim.friction import FrictionModel
from fjrc_sim.modes import RK4_FRICTION_MAX_RATE_H
from fjrc_sim.plant import FlexibleJointPlant, PlantState, compiled_step
from fjrc_sim.robot import FlexibleJointRobot
from fjrc_sim.simulator import Simulator

PERIOD_S = 1e-3
COULOMB_NM = np.array([30.0, 150.0, 75.0, 3.0, 3.0, 0.5])
# the controller-unknown viscous part: 5 % of the robot's motor damping D
VISCOUS_SHARE_OF_D = 0.05
# Accuracy asked of the plant with friction: positions within this of a run with 10 times the
# sub-steps, below the link encoder's resolution 2 pi / 2^22 = 1.5e-6 rad
POSITION_BOUND_RAD = 1e-6


def typical_overrides(robot_description) -> dict[str, object]:
    viscous = VISCOUS_SHARE_OF_D * robot_description.drives.motor_damping_nm_s_per_rad
    return {
        "friction.coulomb_nm": COULOMB_NM.tolist(),
        "friction.static_nm": (1.5 * COULOMB_NM).tolist(),
        "friction.stribeck_velocity_rad_s": 0.05,
        "friction.viscous_nm_s_per_rad": viscous.tolist(),
        "friction.sign_velocity_rad_s": 1.0e-4,
    }


@pytest.fixture(scope="module")
def simulator(robot_description) -> Simulator:
    """The nominal simulator with the typical friction."""
    return Simulator.from_files(overrides=typical_overrides(robot_description))


def reversing_torque(robot: FlexibleJointRobot, q0: np.ndarray):
    """Gravity at q0 plus 10-15 % of each torque limit at 2-8 Hz: every motor reverses through
    theta' = 0 5 to 16 times in 1 s, far faster than friction alone could stop it."""
    limit = robot.description.drives.torque_limit_nm
    gravity = robot.gravity(q0)
    amplitude = limit * np.array([0.10, 0.12, 0.10, 0.15, 0.15, 0.15])
    frequency = 2.0 * np.array([1.0, 1.5, 2.0, 3.0, 2.5, 4.0])
    return lambda t: gravity + amplitude * np.sin(2 * np.pi * frequency * t + np.arange(6))


# -- the torque ----------------------------------------------------------------------------------


def test_torque_follows_its_formula():
    """tau_f at chosen rates against the formula written out per axis with math's exp and tanh:
    zero at rest, odd in w, the Stribeck hump (near Fs just past w_eps, falling to Fc + Fv w well
    past ws), and with Fs == Fc no Stribeck term at all (ws then changes nothing). Each term of
    the formula passes through at most 32 roundings (exp and tanh counted at 4 ulps each, their
    arguments' roundings carried by their slopes)."""
    fc = COULOMB_NM
    model = FrictionModel(fc, 1.5 * fc, np.full(6, 0.05), np.full(6, 2.0), 1e-4)

    def formula(w: float, i: int, m: FrictionModel) -> tuple[float, float]:
        ratio = w / m.stribeck_velocity_rad_s[i]
        stribeck = (m.static_nm[i] - m.coulomb_nm[i]) * math.exp(-ratio * ratio)
        sign = math.tanh(w / m.sign_velocity_rad_s)
        value = (m.coulomb_nm[i] + stribeck) * sign + m.viscous_nm_s_per_rad[i] * w
        terms = (m.coulomb_nm[i] + stribeck * (1.0 + ratio * ratio)) * abs(sign) + abs(
            m.viscous_nm_s_per_rad[i] * w
        )
        return value, terms

    rates = [1e-5, 1e-4, 3e-4, 1e-3, 0.01, 0.05, 0.1, 0.5, 2.0]
    for w in rates + [-w for w in rates]:
        torque = model.torque(np.full(6, w))
        for i in range(6):
            value, terms = formula(w, i, model)
            assert abs(torque[i] - value) <= gamma(32) * terms, (w, i)
    np.testing.assert_array_equal(model.torque(np.zeros(6)), np.zeros(6))
    w = np.array([3e-4, -3e-4, 0.02, -0.02, 0.3, -0.3])
    np.testing.assert_array_equal(model.torque(-w), -model.torque(w))
    # the hump: near Fs (+ Fv w) past a few w_eps, Fc + Fv w far past ws
    at_breakaway = model.torque(np.full(6, 1e-3))
    assert np.all(at_breakaway > 1.49 * fc) and np.all(at_breakaway < 1.5 * fc + 2.0 * 1e-3)
    sliding = model.torque(np.full(6, 0.5))
    np.testing.assert_allclose(sliding, fc + 2.0 * 0.5, rtol=gamma(32))
    # Fs == Fc: Coulomb and viscous only, whatever ws
    flat = FrictionModel(fc, fc, np.full(6, 0.05), np.full(6, 2.0), 1e-4)
    flat_wide = FrictionModel(fc, fc, np.full(6, 5.0), np.full(6, 2.0), 1e-4)
    for w in rates:
        np.testing.assert_array_equal(flat.torque(np.full(6, w)), flat_wide.torque(np.full(6, w)))
        expected = fc * math.tanh(w / 1e-4) + 2.0 * w
        assert np.all(np.abs(flat.torque(np.full(6, w)) - expected) <= gamma(32) * (fc + 2.0 * w))
    assert FrictionModel.none().is_zero and not model.is_zero
    assert not FrictionModel(np.zeros(6), np.zeros(6), np.full(6, 0.05), np.full(6, 1.0), 1e-4).is_zero


@pytest.mark.parametrize(
    "stribeck_velocity, sign_velocity", [(0.05, 1e-4), (0.002, 1e-3)], ids=["typical", "steep-stribeck"]
)
def test_max_slope_is_the_slope_at_rest(stribeck_velocity, sign_velocity):
    """Central differences of tau_f over fine grids of rates around 0 and through the Stribeck
    fall (steps of w_eps / 1e3: truncation and rounding below 1e-5 of the slopes): never steeper,
    up or down, than max_slope = Fs / w_eps + Fv, and that is the slope at w = 0, also where the
    Stribeck fall is steep (ws = 2 w_eps)."""
    fc = COULOMB_NM
    model = FrictionModel(fc, 1.5 * fc, np.full(6, stribeck_velocity), np.full(6, 2.0), sign_velocity)
    dw = sign_velocity * 1e-3
    grid = np.concatenate(
        [np.linspace(-20 * sign_velocity, 20 * sign_velocity, 4001), np.linspace(-0.2, 0.2, 4001)]
    )
    slopes = np.array(
        [(model.torque(np.full(6, w + dw)) - model.torque(np.full(6, w - dw))) / (2 * dw) for w in grid]
    )
    bound = model.max_slope_nm_s_per_rad
    np.testing.assert_array_equal(bound, 1.5 * fc / sign_velocity + 2.0)
    assert np.all(np.abs(slopes) <= bound * (1.0 + 1e-5))
    np.testing.assert_allclose(np.abs(slopes).max(axis=0), bound, rtol=1e-5)
    assert np.all(slopes.min(axis=0) < 0.0)  # the Stribeck fall is in the grid


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"friction.coulomb_nm": -1.0}, r"'friction.coulomb_nm' must be >= 0"),
        (
            {"friction.coulomb_nm": [30.0, 150.0, 75.0, 3.0, 3.0, 0.5], "friction.static_nm": 40.0},
            r"'friction.static_nm' must be >= 'friction.coulomb_nm' .* axes \[2, 3\]",
        ),
        ({"friction.coulomb_nm": 10.0}, r"'friction.static_nm' must be >= 'friction.coulomb_nm'"),
        ({"friction.stribeck_velocity_rad_s": [0.05, 0.05, 0.0, 0.05, 0.05, 0.05]},
         r"'friction.stribeck_velocity_rad_s' must be > 0"),
        ({"friction.viscous_nm_s_per_rad": -0.5}, r"'friction.viscous_nm_s_per_rad' must be >= 0"),
        ({"friction.sign_velocity_rad_s": 0.0}, r"'friction.sign_velocity_rad_s' must be > 0"),
        ({"friction.sign_velocity_rad_s": [1e-4] * 6}, r"'friction.sign_velocity_rad_s' must be a number"),
        ({"friction.coulomb_nm": [1.0, 2.0]}, r"'friction.coulomb_nm' must have 6 entries"),
        ({"friction.static_nm": "high"}, r"'friction.static_nm' must be a list of numbers"),
        ({"friction.colomb_nm": 1.0}, r"unknown parameter.*friction.colomb_nm"),
    ],
)
def test_bad_friction_parameters_are_rejected_naming_the_key(overrides, match):
    with pytest.raises(ParameterError, match=match):
        Simulator.from_files(overrides=overrides)


def test_friction_parameters_reach_the_plant(simulator, robot_description):
    """One number is every axis', a list one per axis; the simulator's plant has that friction."""
    model = simulator.config.friction
    np.testing.assert_array_equal(model.coulomb_nm, COULOMB_NM)
    np.testing.assert_array_equal(model.static_nm, 1.5 * COULOMB_NM)
    np.testing.assert_array_equal(model.stribeck_velocity_rad_s, np.full(6, 0.05))
    assert model.sign_velocity_rad_s == 1e-4
    assert simulator.plant.friction is model and simulator.plant._kernel.has_friction


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("coulomb_nm", -np.ones(6), "'coulomb_nm' out of range"),
        ("static_nm", np.zeros(6), "'static_nm' out of range"),
        ("stribeck_velocity_rad_s", np.zeros(6), "'stribeck_velocity_rad_s' out of range"),
        ("viscous_nm_s_per_rad", -np.ones(6), "'viscous_nm_s_per_rad' out of range"),
        ("sign_velocity_rad_s", 0.0, "'sign_velocity_rad_s' out of range"),
        ("static_nm", np.ones(5), "differ in size"),
        ("coulomb_nm", np.full(6, np.nan), "'coulomb_nm' must be a finite"),
    ],
)
def test_friction_model_checks_its_fields(field, value, match):
    fields = {
        "coulomb_nm": np.ones(6),
        "static_nm": np.full(6, 2.0),
        "stribeck_velocity_rad_s": np.full(6, 0.05),
        "viscous_nm_s_per_rad": np.zeros(6),
        "sign_velocity_rad_s": 1e-4,
    }
    with pytest.raises(ValueError, match=match):
        FrictionModel(**{**fields, field: value})


# -- the plant without friction: the same computation --------------------------------------------


@pytest.mark.parametrize("implementation", ["compiled", "numpy"])
def test_zero_friction_is_bit_identical_to_a_plant_without_it(nominal_robot, implementation):
    """None, FrictionModel.none() and the simulator's default (friction.* all zero) give state
    vectors == those of a plant built without the argument, period by period, and the same
    derivative; non-zero friction does change them."""
    q0 = np.array([0.2, 0.3, -0.3, 0.5, -0.6, 0.4])
    torque = reversing_torque(nominal_robot, q0)
    plain = FlexibleJointPlant.at_rest(nominal_robot, q0, implementation)
    others = [
        FlexibleJointPlant.at_rest(nominal_robot, q0, implementation, None),
        FlexibleJointPlant.at_rest(nominal_robot, q0, implementation, FrictionModel.none()),
    ]
    x = plain.state_vector.copy()
    tau = torque(0.0)
    for other in others:
        assert np.array_equal(other.derivative(x, tau), plain.derivative(x, tau))
    for i in range(200):
        tau = torque(i * PERIOD_S)
        plain.advance(tau, PERIOD_S, 3)
        for other in others:
            other.advance(tau, PERIOD_S, 3)
            assert np.array_equal(other.state_vector, plain.state_vector), i
    default = Simulator.from_files(overrides={"integrator_implementation": implementation})
    assert default.config.friction.is_zero and default.integrator.substeps == 3
    reference = FlexibleJointPlant.at_rest(default.robot, default.config.initial_q_rad, implementation)
    for i in range(100):
        default.advance(torque(i * PERIOD_S))
        reference.advance(torque(i * PERIOD_S), PERIOD_S, 3)
        assert np.array_equal(default.plant.state_vector, reference.state_vector), i
    rough = FrictionModel(COULOMB_NM, 1.5 * COULOMB_NM, np.full(6, 0.05), np.zeros(6), 1e-4)
    with_friction = FlexibleJointPlant.at_rest(nominal_robot, q0, implementation, rough)
    with_friction.advance(torque(0.0), PERIOD_S, 40)
    plain = FlexibleJointPlant.at_rest(nominal_robot, q0, implementation)
    plain.advance(torque(0.0), PERIOD_S, 40)
    assert not np.array_equal(with_friction.state_vector, plain.state_vector)


def test_kernel_takes_friction_only_when_there_is_some(nominal_robot):
    """compiled_step sets friction on the kernel only if it is non-zero; set_friction checks sizes
    and the two widths, and all zero turns friction off."""
    assert not compiled_step(nominal_robot).has_friction
    assert not compiled_step(nominal_robot, FrictionModel.none()).has_friction
    typical = FrictionModel(COULOMB_NM, 1.5 * COULOMB_NM, np.full(6, 0.05), np.zeros(6), 1e-4)
    step = compiled_step(nominal_robot, typical)
    assert step.has_friction
    zeros, ws = np.zeros(6), np.full(6, 0.05)
    step.set_friction(zeros, zeros, ws, zeros, 1e-4)
    assert not step.has_friction
    with pytest.raises(ValueError, match="static_nm must have 6 entries, got 5"):
        step.set_friction(zeros, np.zeros(5), ws, zeros, 1e-4)
    with pytest.raises(ValueError, match="sign_velocity_rad_s must be finite and > 0"):
        step.set_friction(zeros, zeros, ws, zeros, 0.0)
    with pytest.raises(ValueError, match="stribeck_velocity_rad_s must be > 0"):
        step.set_friction(zeros, zeros, np.zeros(6), zeros, 1e-4)


# -- compiled against numpy ----------------------------------------------------------------------


def test_compiled_period_with_friction_matches_numpy(simulator):
    """One period of the simulator's sub-steps from 12 random states, half of them with motors
    inside the smooth sign's width (|theta'| < 3 w_eps, where tau_f is steepest) and torques
    around the breakaway level: compiled and numpy (classic RK4 on derivative) agree to the sum
    of their rounding bounds, and the period moved the state by far more than that."""
    robot, substeps = simulator.robot, simulator.integrator.substeps
    model = simulator.config.friction
    rng = np.random.default_rng(7)
    limit = robot.description.drives.torque_limit_nm
    for i in range(12):
        q = rng.uniform(robot.lower_limit_rad * 0.8, robot.upper_limit_rad * 0.8)
        h = robot.gravity(q) + rng.uniform(-0.1, 0.1, 6) * limit
        v = rng.uniform(-1.0, 1.0, 6)
        slow = i % 2 == 0
        theta_dot = rng.uniform(-3e-4, 3e-4, 6) if slow else v + rng.uniform(-0.5, 0.5, 6)
        start = PlantState(q, v, q + h / robot.stiffness_nm_per_rad, theta_dot)
        push = rng.uniform(-2.0, 2.0, 6) * model.static_nm if slow else rng.uniform(-0.3, 0.3, 6) * limit
        tau = h + push
        compiled = FlexibleJointPlant(robot, start, "compiled", model)
        reference = FlexibleJointPlant(robot, start, "numpy", model)
        compiled.advance(tau, PERIOD_S, substeps)
        reference.advance(tau, PERIOD_S, substeps)
        bound, _ = period_rounding(robot, start.as_vector(), tau, PERIOD_S, substeps, friction=model)
        difference = np.abs(compiled.state_vector - reference.state_vector)
        assert np.all(difference <= 2.0 * bound), (i, np.max(difference / bound))
        moved = np.abs(reference.state_vector - start.as_vector())
        assert np.max(moved[18:] / (2.0 * bound[18:])) > 1e3  # the motors' rates really changed


# -- sub-steps and accuracy ----------------------------------------------------------------------


def test_friction_decides_the_substeps_when_it_is_stiffer(simulator, robot_description):
    """Typical friction: its stiffest pole max_i(slope_i / J_i) (J2: 2.25e6 / 242 = 9.3e3 /s) asks
    for ceil(rate h / 0.3) = 31 sub-steps, against the elastic modes' 3; the summary says friction
    decides. An explicit count below that is refused naming 'substeps' and the count needed."""
    choice = simulator.integrator
    model = simulator.config.friction
    rate = float(np.max(model.max_slope_nm_s_per_rad / simulator.robot.reflected_inertia_kg_m2))
    assert choice.friction_rate_per_s == rate
    assert choice.substeps == math.ceil(rate * PERIOD_S / RK4_FRICTION_MAX_RATE_H) == 31
    assert rate * PERIOD_S / choice.substeps <= RK4_FRICTION_MAX_RATE_H
    assert choice.friction_decides and "friction decides" in choice.summary(PERIOD_S)
    assert "friction" not in Simulator.from_files().integrator.summary(PERIOD_S)
    overrides = typical_overrides(robot_description)
    assert Simulator.from_files(overrides={**overrides, "substeps": 40}).integrator.substeps == 40
    with pytest.raises(ParameterError, match=r"'substeps': 5 sub-steps .* friction pole .* at least 31"):
        Simulator.from_files(overrides={**overrides, "substeps": 5})
    # a count too low for both rules names the larger need
    with pytest.raises(ParameterError, match=r"'substeps': 1 sub-steps give w_max h .* at least 31"):
        Simulator.from_files(overrides={**overrides, "substeps": 1, "plant.payload_mass_kg": 0.0})


def run_positions(plant: FlexibleJointPlant, torque, periods: int, substeps: int) -> np.ndarray:
    """(periods, 12): q and theta after each period."""
    out = np.empty((periods, 12))
    for i in range(periods):
        plant.advance(torque(i * PERIOD_S), PERIOD_S, substeps)
        out[i, :6], out[i, 6:] = plant.state_vector[:6], plant.state_vector[12:18]
    return out


def test_chosen_substeps_are_accurate_against_ten_times_as_many(simulator):
    """1 s of torques reversing every motor through theta' = 0 5 to 16 times: link and motor
    positions with the chosen sub-steps within POSITION_BOUND_RAD (1e-6 rad) of a run with 10 times
    as many at every period (the friction rule's constant comes from this comparison, fjrc_sim.modes:
    1e-7 rad there). The elastic modes' count alone (3 sub-steps) misses it by far."""
    robot, substeps = simulator.robot, simulator.integrator.substeps
    q0 = simulator.config.initial_q_rad
    torque = reversing_torque(robot, q0)

    def run(count: int) -> np.ndarray:
        plant = FlexibleJointPlant.at_rest(robot, q0, "compiled", simulator.config.friction)
        return run_positions(plant, torque, 1000, count)

    fine = run(10 * substeps)
    motor_rates = np.diff(fine[:, 6:], axis=0)
    assert np.all((np.diff(np.sign(motor_rates), axis=0) != 0).sum(axis=0) >= 4)  # reversals
    assert np.max(np.abs(run(substeps) - fine)) < POSITION_BOUND_RAD
    assert np.max(np.abs(run(3) - fine)) > 3.0 * POSITION_BOUND_RAD


def test_friction_takes_out_the_energy_it_dissipates(simulator):
    """Energy balance over 0.2 s of reversing torques: E(T) - E(0) = W_tau - W_D - W_f, with
    W_tau = int tau . theta', W_D = int D theta'^2, W_f = int tau_f(theta') . theta' (>= 0),
    integrated along the plant's trajectory by the same RK4 steps (classic RK4 on the plant's
    derivative with the three powers appended, the numpy plant's own steps).

    For the exact solution the balance is exact; RK4 leaves a residual of the size of its error on
    the invariant I = E - W_tau + W_D + W_f, at most |dI/dy| . |y - y_exact|, where the state error
    is estimated by the difference from the run with 10 times the sub-steps (doubled), plus
    the rounding of E (its terms, a few thousand J, 1e-12 relative at most). W_f is several J,
    far above that bound: a friction torque of the wrong sign, or one the plant did not apply as
    FrictionModel.torque says, breaks the balance by W_f."""
    robot, substeps = simulator.robot, simulator.integrator.substeps
    model = simulator.config.friction
    q0 = simulator.config.initial_q_rad
    torque = reversing_torque(robot, q0)
    d = robot.motor_damping_nm_s_per_rad

    def run(count: int) -> tuple[np.ndarray, FlexibleJointPlant]:
        plant = FlexibleJointPlant.at_rest(robot, q0, "numpy", model)

        def f(y, tau):
            theta_dot = y[18:24]
            powers = [tau @ theta_dot, d @ (theta_dot * theta_dot), model.torque(theta_dot) @ theta_dot]
            return np.concatenate([plant.derivative(y[:24], tau), powers])

        y, h = np.concatenate([plant.state_vector, np.zeros(3)]), PERIOD_S / count
        for i in range(200):
            tau = torque(i * PERIOD_S)
            for _ in range(count):
                k1 = f(y, tau)
                k2 = f(y + 0.5 * h * k1, tau)
                k3 = f(y + 0.5 * h * k2, tau)
                k4 = f(y + h * k3, tau)
                y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return y, plant

    y, plant = run(substeps)
    fine, _ = run(10 * substeps)
    start = FlexibleJointPlant.at_rest(robot, q0).energy()

    def energy(x: np.ndarray) -> float:
        return plant.energy(PlantState.from_vector(x))

    w_tau, w_d, w_f = y[24:]
    residual = energy(y[:24]) - start - w_tau + w_d + w_f
    gradient = np.abs(jacobian(lambda x: np.array([energy(x)]), y[:24])[0])
    bound = 2.0 * (gradient @ np.abs(y[:24] - fine[:24]) + np.sum(np.abs(y[24:] - fine[24:])))
    bound += 1e-12 * (abs(start) + abs(energy(y[:24])) + np.sum(np.abs(y[24:])))
    assert abs(residual) <= bound
    assert w_f > 1.0 and w_f > 1e3 * bound  # friction did take out energy, far above the bound
