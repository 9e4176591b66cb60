"""What the drives report (fjrc_sim.sensors and Simulator.measured_vector): exact by default,
whole encoder counts, the noise's statistics and draws, the velocity estimate against the
first-order filter's response, and one reading per committed period."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.tolerances import UNIT_ROUNDOFF, gamma

from fjrc_msgs_bridge.parameters import ParameterError
from fjrc_sim.sensors import Sensors, SensorSettings
from fjrc_sim.simulator import Simulator

PERIOD_S = 1e-3
GEAR = np.array([220.0, 220.0, 180.0, 120.0, 120.0, 90.0])  # robot.drives.gear_ratio
PRACTICAL = {
    "sensors.motor_encoder_counts_per_rev": 2**20,
    "sensors.link_encoder_counts_per_rev": 2**22,
    "sensors.noise_rms_counts": 0.5,
    "sensors.noise_seed": 7,
    "sensors.velocity": "drive_estimate",
    "sensors.velocity_cutoff_hz": 250.0,
}


def settings(**values) -> SensorSettings:
    return SensorSettings(**values)


def resting_state(q: np.ndarray, theta: np.ndarray) -> np.ndarray:
    return np.concatenate([q, np.zeros(6), theta, np.zeros(6)])


def moving_torque(simulator: Simulator) -> np.ndarray:
    extra = np.array([300.0, -400.0, 200.0, 30.0, -30.0, 10.0])
    return simulator.robot.gravity(simulator.config.initial_q_rad) + extra


def assert_whole_counts(positions: np.ndarray, resolution: np.ndarray) -> None:
    """positions = counts r rounded once; dividing by r again rounds once more: within gamma(2)
    |counts| of a whole number (an unquantized position is off by up to half a count)."""
    counts = positions / resolution
    assert np.all(np.abs(counts - np.rint(counts)) <= gamma(2) * np.abs(np.rint(counts)))


# -- settings ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"sensors.motor_encoder_counts_per_rev": -1}, "'sensors.motor_encoder_counts_per_rev' must be >= 0"),
        ({"sensors.link_encoder_counts_per_rev": 1.5}, "'sensors.link_encoder_counts_per_rev' must be an"),
        ({"sensors.noise_rms_counts": -0.1}, "'sensors.noise_rms_counts' must be >= 0"),
        (
            {"sensors.noise_rms_counts": 0.5, "sensors.motor_encoder_counts_per_rev": 2**20},
            "'sensors.noise_rms_counts' is 0.5 counts but 'sensors.link_encoder_counts_per_rev' is 0",
        ),
        ({"sensors.noise_seed": -3}, "'sensors.noise_seed' must be >= 0"),
        ({"sensors.velocity": "filtered"}, "'sensors.velocity' must be one of"),
        ({"sensors.velocity_cutoff_hz": 0.0}, "'sensors.velocity_cutoff_hz' must be > 0"),
        ({"sensors.resolution": 3}, "unknown parameter.*sensors.resolution"),
    ],
)
def test_bad_sensor_settings_are_refused_naming_the_key(overrides, match):
    with pytest.raises(ParameterError, match=match):
        Simulator.from_files(overrides=overrides)


def test_the_settings_default_to_exact_sensors():
    simulator = Simulator.from_files()
    assert simulator.config.sensors == SensorSettings() and simulator.config.sensors.is_exact
    assert not Simulator.from_files(overrides={"sensors.velocity": "drive_estimate"}).config.sensors.is_exact


# -- exact sensors ------------------------------------------------------------------------------------


def test_exact_sensors_report_the_plant_state_itself():
    simulator = Simulator.from_files()
    torque = moving_torque(simulator)
    np.testing.assert_array_equal(simulator.measured_vector, simulator.plant.state_vector)
    for _ in range(20):
        simulator.advance(torque)
        np.testing.assert_array_equal(simulator.measured_vector, simulator.plant.state_vector)
    assert np.abs(simulator.measured_vector[6:12]).max() > 1e-3  # it moved
    with pytest.raises(ValueError):
        simulator.measured_vector[0] = 0.0
    # the class itself, exact, on arbitrary states: the state, to the bit
    rng = np.random.default_rng(1)
    states = rng.normal(size=(5, 24))
    sensors = Sensors(SensorSettings(), GEAR, PERIOD_S, states[0])
    np.testing.assert_array_equal(sensors.reading, states[0])
    for x in states[1:]:
        np.testing.assert_array_equal(sensors.measure(x), x)


# -- encoders -----------------------------------------------------------------------------------------


def test_resolutions_are_a_revolution_over_the_counts_on_each_side_of_the_gear():
    sensors = Sensors(settings(motor_encoder_counts_per_rev=1000, link_encoder_counts_per_rev=4000),
                      GEAR, PERIOD_S, np.zeros(24))
    np.testing.assert_allclose(sensors.link_resolution_rad, 2 * math.pi / 4000, rtol=gamma(2))
    np.testing.assert_allclose(sensors.motor_resolution_rad, 2 * math.pi / (1000 * GEAR), rtol=gamma(3))
    assert Sensors(settings(), GEAR, PERIOD_S, np.zeros(24)).link_resolution_rad is None


def test_without_noise_a_reading_is_the_nearest_whole_count_and_velocities_stay_exact():
    rng = np.random.default_rng(2)
    chosen = settings(motor_encoder_counts_per_rev=5000, link_encoder_counts_per_rev=3000)
    x = rng.uniform(-2.0, 2.0, 24)
    sensors = Sensors(chosen, GEAR, PERIOD_S, x)
    reading = sensors.measure(x)
    r_link, r_motor = sensors.link_resolution_rad, sensors.motor_resolution_rad
    np.testing.assert_array_equal(reading[:6], np.rint(x[:6] / r_link) * r_link)
    np.testing.assert_array_equal(reading[12:18], np.rint(x[12:18] / r_motor) * r_motor)
    np.testing.assert_array_equal(reading[6:12], x[6:12])
    np.testing.assert_array_equal(reading[18:], x[18:])
    assert np.abs(reading[:6] - x[:6]).max() > 1e-5  # 3000 counts: a count is 2.1e-3 rad


def test_measured_positions_are_whole_counts_along_a_plant_run():
    simulator = Simulator.from_files(overrides=PRACTICAL)
    sensors, torque = simulator.sensors, moving_torque(simulator)
    for _ in range(30):
        x = simulator.measured_vector
        assert_whole_counts(x[:6], sensors.link_resolution_rad)
        assert_whole_counts(x[12:18], sensors.motor_resolution_rad)
        assert np.abs(x[:6] - simulator.plant.state_vector[:6]).max() <= 3 * sensors.link_resolution_rad.max()
        simulator.advance(torque)
    assert np.any(simulator.measured_vector != simulator.plant.state_vector)


def test_noise_is_one_seeded_draw_per_channel_and_reading_added_before_rounding():
    chosen = settings(motor_encoder_counts_per_rev=2**16, link_encoder_counts_per_rev=2**14,
                      noise_rms_counts=1.5, noise_seed=11)
    rng = np.random.default_rng(3)
    states = rng.uniform(-1.0, 1.0, (50, 24))
    sensors = Sensors(chosen, GEAR, PERIOD_S, states[0])
    readings = [sensors.reading.copy()] + [sensors.measure(x) for x in states[1:]]
    draws = np.random.default_rng(11).standard_normal((50, 12)) * 1.5
    r_link, r_motor = sensors.link_resolution_rad, sensors.motor_resolution_rad
    expected_q = np.rint(states[:, :6] / r_link + draws[:, :6]) * r_link
    expected_theta = np.rint(states[:, 12:18] / r_motor + draws[:, 6:]) * r_motor
    np.testing.assert_array_equal(np.array(readings)[:, :6], expected_q)
    np.testing.assert_array_equal(np.array(readings)[:, 12:18], expected_theta)
    # reset: back to the first reading and the same draws
    again = sensors.reset(states[0])
    np.testing.assert_array_equal(again, readings[0])
    np.testing.assert_array_equal(sensors.measure(states[1]), readings[1])


def _rounded_noise_moments(u: float, sigma: float) -> tuple[float, float, float]:
    """E[e], E[e^2], E[e^4] of e = round(u + n) - round(u), n ~ N(0, sigma^2), summed over the
    integers k with P(round(u + n) = k) = Phi((k + 1/2 - u) / sigma) - Phi((k - 1/2 - u) / sigma)."""
    centre = round(u)
    span = math.ceil(12 * sigma) + 2
    moments = [0.0, 0.0, 0.0]
    for k in range(centre - span, centre + span + 1):
        scale = sigma * math.sqrt(2)
        p = 0.5 * (math.erf((k + 0.5 - u) / scale) - math.erf((k - 0.5 - u) / scale))
        e = k - centre
        moments[0] += p * e
        moments[1] += p * e**2
        moments[2] += p * e**4
    return moments[0], moments[1], moments[2]


def test_noise_on_a_still_arm_has_the_set_rms_in_counts_and_zero_mean():
    """counts - round(true / r) over many readings of one still state: per channel, the sample mean
    and mean square against their exact values for Gaussian noise rounded to whole counts (within 5
    standard errors); those are sigma^2 + between 0 and 1/3 (the rounding), and a mean below
    1/2 count: the rms matches noise_rms_counts."""
    sigma, readings = 2.0, 8000
    simulator = Simulator.from_files(overrides={**PRACTICAL, "sensors.noise_rms_counts": sigma})
    still = simulator.plant.state_vector.copy()
    sensors = simulator.sensors
    r = np.concatenate([sensors.link_resolution_rad, sensors.motor_resolution_rad])
    true = np.concatenate([still[:6], still[12:18]])
    measured = np.array([sensors.measure(still) for _ in range(readings)])
    errors = np.concatenate([measured[:, :6], measured[:, 12:18]], axis=1) / r - np.rint(true / r)
    errors = np.rint(errors)  # whole counts (test_measured_positions_are_whole_counts_...)
    bias, variance = 0.0, 0.0  # of the mean over all channels
    for channel in range(12):
        mean, second, fourth = _rounded_noise_moments(float(true[channel] / r[channel]), sigma)
        assert sigma**2 <= second <= sigma**2 + 1 / 3 and abs(mean) < 0.5
        e = errors[:, channel]
        assert abs(e.mean() - mean) <= 5 * math.sqrt((second - mean**2) / readings)
        assert abs(np.mean(e**2) - second) <= 5 * math.sqrt((fourth - second**2) / readings)
        bias += (e.mean() - mean) / 12
        variance += (second - mean**2) / readings / 12**2
    assert abs(bias) <= 5 * math.sqrt(variance)
    rms = math.sqrt(np.mean(errors**2))
    assert sigma - 0.1 <= rms <= math.sqrt(sigma**2 + 1 / 3) + 0.1


# -- velocity estimate --------------------------------------------------------------------------------


def estimating(cutoff_hz: float, **encoders) -> SensorSettings:
    return settings(velocity="drive_estimate", velocity_cutoff_hz=cutoff_hz, **encoders)


def test_the_first_reading_reports_the_true_velocity():
    x = np.random.default_rng(4).normal(size=24)
    sensors = Sensors(estimating(100.0), GEAR, PERIOD_S, x)
    np.testing.assert_array_equal(sensors.reading, x)
    np.testing.assert_array_equal(sensors.reset(x), x)


def test_the_difference_quotient_of_a_ramp_is_exact_once_the_filter_settles():
    """Positions 0.5 + k 2^-10 (exact in binary) starting from a reported velocity of 0: the
    difference quotient is c = 2^-10 / T rounded once, every period; the filter reaches it as
    c (1 - (1 - a)^k), its own rounding (3 roundings a step, contracted by 1 - a) staying below
    gamma(3) 3 |c| / a."""
    sensors = Sensors(estimating(50.0), GEAR, PERIOD_S, resting_state(np.full(6, 0.5), np.full(6, 0.5)))
    a = sensors.filter_gain
    assert a == pytest.approx(1 - math.exp(-2 * math.pi * 50.0 * PERIOD_S), rel=1e-15)
    c = 2.0**-10 / PERIOD_S
    for k in range(1, 400):
        p = 0.5 + k * 2.0**-10
        reading = sensors.measure(resting_state(np.full(6, p), np.full(6, p)))
        velocity = np.concatenate([reading[6:12], reading[18:]])
        bound = (1 - a) ** k * c + gamma(3) * 3 * c / a + UNIT_ROUNDOFF * c
        assert np.all(np.abs(velocity - c) <= bound)
        if k == 1:
            assert np.all(np.abs(velocity - a * c) <= 4 * gamma(3) * c)  # one step of the filter
    assert np.all(np.abs(velocity - c) <= 4 * gamma(3) * c / a)  # settled


def test_a_sinusoid_gets_the_filter_response_as_derived():
    """x = A sin(w t) on every channel from rest: once the start has decayed ((1 - a)^k below
    1e-13 of A w), the estimate is the exact velocity A w cos(w t) through G(w) of fjrc_sim.sensors.
    Rounding: a position is off by A (gamma(2) w t + 2 u) (the phase w k T, sin, the product),
    a difference quotient by twice that over T; the filter's gain is at most 1 and its own
    rounding (3 a step on values up to A w, contracted by 1 - a) stays below gamma(3) 2 A w / a;
    A w G e^(j w t) itself is good to a few ulps of A w."""
    amplitude, cutoff_hz = 0.3, 40.0
    w = 2 * math.pi * np.array([1.0, 5.0, 20.0, 40.0, 90.0, 200.0, 2.0, 8.0, 30.0, 60.0, 120.0, 300.0])
    sensors = Sensors(estimating(cutoff_hz), GEAR, PERIOD_S, np.zeros(24))
    t_s, u = PERIOD_S, UNIT_ROUNDOFF
    a = 1 - math.exp(-2 * math.pi * cutoff_hz * t_s)
    z = np.exp(-1j * w * t_s)
    g = (1 - z) / (1j * w * t_s) * a / (1 - (1 - a) * z)
    settle = math.ceil(math.log(1e-13) / math.log(1 - a))
    worst = 0.0
    for k in range(1, settle + 2000):
        t = k * t_s
        p = amplitude * np.sin(w * t)
        reading = sensors.measure(np.concatenate([p[:6], np.zeros(6), p[6:], np.zeros(6)]))
        if k < settle:
            continue
        estimate = np.concatenate([reading[6:12], reading[18:]])
        expected = np.real(amplitude * w * g * np.exp(1j * w * t))  # A w cos(w t) through G
        bound = (
            2 * amplitude * (gamma(2) * w * t + 2 * u) / t_s
            + gamma(3) * 2 * amplitude * w / a
            + (1e-13 + 10 * u) * amplitude * w
        )
        worst = max(worst, float(np.max(np.abs(estimate - expected) / bound)))
    assert worst <= 1.0
    # what G is: with 2 pi fc T = 0.25 nearly the continuous low-pass 1 / (1 + j w / w_c), off by
    # terms of second order in w_c T (here (w_c T)^2 / 4 = 1.6 % covers them)
    w_c = 2 * math.pi * cutoff_hz
    below = w <= w_c
    rtol = (w_c * t_s) ** 2 / 4
    np.testing.assert_allclose(-np.angle(g[below]), np.arctan(w[below] / w_c), rtol=rtol)
    np.testing.assert_allclose(np.abs(g[below]), 1 / np.sqrt(1 + (w[below] / w_c) ** 2), rtol=rtol)


def test_each_velocity_comes_from_its_own_encoder():
    """With a = 1 (a cut-off far above 1/T) the estimate is the difference quotient of the reported
    positions: link velocities in whole link counts per period, motor velocities in whole motor
    counts (the two resolutions incommensurate: 3000 link, 2^16 x gear motor counts a turn)."""
    chosen = estimating(1.0e6, link_encoder_counts_per_rev=3000, motor_encoder_counts_per_rev=2**16)
    rng = np.random.default_rng(5)
    x = rng.uniform(-1.0, 1.0, 24)
    sensors = Sensors(chosen, GEAR, PERIOD_S, x)
    assert sensors.filter_gain == 1.0
    previous = sensors.reading.copy()
    r_link, r_motor = sensors.link_resolution_rad, sensors.motor_resolution_rad
    assert np.all(np.abs(r_link / r_motor - np.rint(r_link / r_motor)) > 0.01)
    for _ in range(20):
        x = x + rng.normal(scale=0.01, size=24)
        reading = sensors.measure(x)
        link = (reading[:6] - previous[:6]) / PERIOD_S
        motor = (reading[12:18] - previous[12:18]) / PERIOD_S
        # y = y + 1 (d - y): d as here, to the bit; then two roundings of the size of d and y
        scale_link = np.abs(link) + np.abs(previous[6:12])
        scale_motor = np.abs(motor) + np.abs(previous[18:])
        assert np.all(np.abs(reading[6:12] - link) <= gamma(3) * scale_link)
        assert np.all(np.abs(reading[18:] - motor) <= gamma(3) * scale_motor)
        assert_whole_counts(reading[:6], r_link)
        assert_whole_counts(reading[12:18], r_motor)
        previous = reading.copy()


# -- in the simulator ----------------------------------------------------------------------------------


def test_the_simulator_reads_once_at_construction_and_once_per_committed_period():
    """A standalone Sensors fed the plant's states gives the same readings to the bit: one reading
    (one set of noise draws) per period; a second simulator (a restart) repeats them."""
    simulator = Simulator.from_files(overrides=PRACTICAL)
    again = Simulator.from_files(overrides=PRACTICAL)
    torque = moving_torque(simulator)
    replica = Sensors(simulator.config.sensors, simulator.robot.description.drives.gear_ratio,
                      PERIOD_S, simulator.plant.state_vector)
    np.testing.assert_array_equal(simulator.measured_vector, replica.reading)
    assert np.all(simulator.measured_vector[[*range(6, 12), *range(18, 24)]] == 0.0)  # at rest
    for _ in range(50):
        simulator.advance(torque)
        again.advance(torque)
        expected = replica.measure(simulator.plant.state_vector)
        np.testing.assert_array_equal(simulator.measured_vector, expected)
        np.testing.assert_array_equal(again.measured_vector, simulator.measured_vector)
    assert np.abs(simulator.measured_vector[6:12] - simulator.plant.state_vector[6:12]).max() > 0.0


def test_the_motor_hold_acts_on_the_measured_motor_position():
    """Realtime with no command: the hold's target is the motor position as the encoder reports
    it (a whole number of motor counts)."""
    simulator = Simulator.from_files(overrides={**PRACTICAL, "mode": "realtime"})
    measured = simulator.measured_vector[12:18].copy()
    assert np.all(measured != simulator.plant.state_vector[12:18])
    simulator.advance_realtime(0.0)
    np.testing.assert_array_equal(simulator.hold_theta, measured)
    assert simulator.hold_periods == 1
