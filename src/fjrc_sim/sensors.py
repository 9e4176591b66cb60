"""What the drives report of the plant's state: encoders and velocity estimates (no rclpy).

Each axis has a link encoder (on the link side of the gear: q) and a motor encoder (on the
motor shaft: theta, which the plant carries reflected to the link side, so one motor count is
2 pi / (counts per rev x gear ratio) of theta). An encoder with 0 counts per rev is exact. A
quantized one reports a whole number of counts,

    counts = round(x / r + n),   reported position = counts r,

with r its resolution and n Gaussian noise of ``noise_rms_counts`` (in counts, added before the
rounding, so a reported position is always a whole number of counts). The noise comes from
``numpy.random.default_rng(noise_seed)``: each reading draws 12 standard normals, link channels
(joint_1..6) then motor channels, and none at all when ``noise_rms_counts`` is 0.

Velocities (``velocity``): ``exact`` reports the plant's; ``drive_estimate`` reports what a
drive computes from its own encoder, the backward difference of the reported positions over the
control period T through a first-order low-pass of cut-off fc:

    d_k = (p_k - p_(k-1)) / T,   y_k = y_(k-1) + a (d_k - y_(k-1)),   a = 1 - exp(-2 pi fc T),

link velocity from the link encoder, motor velocity from the motor encoder. The first reading
(at construction or :meth:`Sensors.reset`) reports the plant's velocity (at rest: 0) and is
the first p_(k-1). For a sinusoid of angular frequency w the steady state of y is the exact
velocity times

    G(w) = (1 - exp(-j w T)) / (j w T) x a / (1 - (1 - a) exp(-j w T)),

close to the continuous low-pass 1 / (1 + j w / (2 pi fc)) when 2 pi fc T << 1 (the
difference's half period of lag and the filter's direct feed-through cancel to first order).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fjrc_msgs_bridge.parameters import ParameterError, ParameterReader
from fjrc_sim.robot import N_JOINTS

VELOCITY_MODES = ("exact", "drive_estimate")
PREFIX = "sensors."


@dataclass(frozen=True)
class SensorSettings:
    """The ``sensors.*`` parameters of ``fjrc_sim`` (config/simulator.yaml), validated."""

    motor_encoder_counts_per_rev: int = 0  # at the motor shaft; 0 = exact
    link_encoder_counts_per_rev: int = 0  # on the link side; 0 = exact
    noise_rms_counts: float = 0.0  # Gaussian, counts, before the rounding
    noise_seed: int = 0
    velocity: str = "exact"  # one of VELOCITY_MODES
    velocity_cutoff_hz: float = 250.0  # drive_estimate: the low-pass's cut-off

    def __post_init__(self) -> None:
        for name in ("motor_encoder_counts_per_rev", "link_encoder_counts_per_rev", "noise_seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ParameterError(f"'{PREFIX}{name}' must be an integer >= 0, got {value!r}")
        if not (math.isfinite(self.noise_rms_counts) and self.noise_rms_counts >= 0.0):
            raise ParameterError(f"'{PREFIX}noise_rms_counts' must be >= 0, got {self.noise_rms_counts}")
        if self.noise_rms_counts > 0.0:
            for name in ("motor_encoder_counts_per_rev", "link_encoder_counts_per_rev"):
                if getattr(self, name) == 0:
                    raise ParameterError(
                        f"'{PREFIX}noise_rms_counts' is {self.noise_rms_counts:g} counts but "
                        f"'{PREFIX}{name}' is 0 (exact): noise is in counts of a quantized encoder"
                    )
        if self.velocity not in VELOCITY_MODES:
            raise ParameterError(
                f"'{PREFIX}velocity' must be one of {sorted(VELOCITY_MODES)}, got {self.velocity!r}"
            )
        if not (math.isfinite(self.velocity_cutoff_hz) and self.velocity_cutoff_hz > 0.0):
            raise ParameterError(f"'{PREFIX}velocity_cutoff_hz' must be > 0, got {self.velocity_cutoff_hz}")

    @classmethod
    def from_parameters(cls, read: ParameterReader) -> SensorSettings:
        """From ``sensors.*``; a key that is absent takes the default above (exact sensors)."""
        defaults = cls()
        return cls(
            motor_encoder_counts_per_rev=read.integer(
                PREFIX + "motor_encoder_counts_per_rev", defaults.motor_encoder_counts_per_rev, minimum=0
            ),
            link_encoder_counts_per_rev=read.integer(
                PREFIX + "link_encoder_counts_per_rev", defaults.link_encoder_counts_per_rev, minimum=0
            ),
            noise_rms_counts=read.number(
                PREFIX + "noise_rms_counts", defaults.noise_rms_counts, non_negative=True
            ),
            noise_seed=read.integer(PREFIX + "noise_seed", defaults.noise_seed, minimum=0),
            velocity=read.string(PREFIX + "velocity", defaults.velocity, choices=VELOCITY_MODES),
            velocity_cutoff_hz=read.number(
                PREFIX + "velocity_cutoff_hz", defaults.velocity_cutoff_hz, positive=True
            ),
        )

    @property
    def is_exact(self) -> bool:
        """Both encoders exact and the velocities exact: every reading is the plant's state."""
        return (
            self.motor_encoder_counts_per_rev == 0
            and self.link_encoder_counts_per_rev == 0
            and self.velocity == "exact"
        )


    def summary(self) -> str:
        """One line for a log."""
        if self.is_exact:
            return "exact sensors"
        velocity = (
            f"drive estimate through {self.velocity_cutoff_hz:g} Hz"
            if self.velocity == "drive_estimate"
            else "exact"
        )
        return (
            f"encoders: link {_counts(self.link_encoder_counts_per_rev)}, motor "
            f"{_counts(self.motor_encoder_counts_per_rev)}, noise {self.noise_rms_counts:g} counts rms; "
            f"velocity {velocity}"
        )


def _counts(counts_per_rev: int) -> str:
    return f"{counts_per_rev} counts/rev" if counts_per_rev else "exact"


class Sensors:
    """Readings [q, q', theta, theta'] (24,) of the plant's state, one per control period.

    ``gear_ratio`` (6,): motor turns per link turn (``robot.drives.gear_ratio``); ``period_s``:
    the control period T. Construction takes the first reading of ``initial_state`` (24,), as
    :meth:`reset` does; :meth:`measure` then takes one reading per period; :attr:`reading` is
    the last one.
    """

    def __init__(
        self, settings: SensorSettings, gear_ratio: np.ndarray, period_s: float, initial_state: np.ndarray
    ) -> None:
        gear = np.asarray(gear_ratio, dtype=float)
        if gear.shape != (N_JOINTS,) or not np.all(gear > 0.0):
            raise ValueError(f"gear_ratio must be {N_JOINTS} positive numbers, got {gear_ratio!r}")
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.settings = settings
        self.period_s = float(period_s)
        link, motor = settings.link_encoder_counts_per_rev, settings.motor_encoder_counts_per_rev
        # (6,) rad per count of q and of theta, or None for an exact encoder
        self.link_resolution_rad = np.full(N_JOINTS, 2 * math.pi / link) if link else None
        self.motor_resolution_rad = 2 * math.pi / (motor * gear) if motor else None
        self.estimates_velocity = settings.velocity == "drive_estimate"
        self.filter_gain = 1.0 - math.exp(-2 * math.pi * settings.velocity_cutoff_hz * self.period_s)
        self._noise = settings.noise_rms_counts
        self._rng = np.random.default_rng(settings.noise_seed)
        self._previous = np.empty(2 * N_JOINTS)  # [q, theta] last reported
        self._estimate = np.empty(2 * N_JOINTS)  # [q', theta'] filter state
        self._reading = np.empty(4 * N_JOINTS)
        self.reset(initial_state)

    @property
    def is_exact(self) -> bool:
        return self.settings.is_exact

    @property
    def reading(self) -> np.ndarray:
        """Read-only view of the last reading (24,) [q, q', theta, theta']."""
        view = self._reading.view()
        view.flags.writeable = False
        return view

    def reset(self, state: np.ndarray) -> np.ndarray:
        """Back to construction: the noise generator re-seeded, the first reading of ``state``
        (its velocity estimate the plant's velocity), returned as :meth:`measure` does."""
        self._rng = np.random.default_rng(self.settings.noise_seed)
        x = self._checked(state)
        n = N_JOINTS
        positions = self._positions(x)
        self._previous[:] = positions
        self._estimate[:n] = x[n : 2 * n]
        self._estimate[n:] = x[3 * n :]
        return self._fill(positions, x)

    def measure(self, state: np.ndarray) -> np.ndarray:
        """The reading of ``state`` (24,) [q, q', theta, theta'] one control period after the
        last one: a new (24,) array [q, q', theta, theta'] as the drives report them."""
        x = self._checked(state)
        positions = self._positions(x)
        if self.estimates_velocity:
            difference = (positions - self._previous) / self.period_s
            self._estimate += self.filter_gain * (difference - self._estimate)
        self._previous[:] = positions
        return self._fill(positions, x)

    # -- parts --------------------------------------------------------------------------
    @staticmethod
    def _checked(state: np.ndarray) -> np.ndarray:
        x = np.asarray(state, dtype=float)
        if x.shape != (4 * N_JOINTS,):
            raise ValueError(f"a state vector has {4 * N_JOINTS} entries, got shape {x.shape}")
        return x

    def _positions(self, x: np.ndarray) -> np.ndarray:
        """[q, theta] (12,) as reported: whole counts of each quantized encoder, exact otherwise."""
        n = N_JOINTS
        noise = self._rng.standard_normal(2 * n) * self._noise if self._noise > 0.0 else None
        positions = np.concatenate([x[:n], x[2 * n : 3 * n]])
        encoders = ((slice(0, n), self.link_resolution_rad), (slice(n, 2 * n), self.motor_resolution_rad))
        for channels, resolution in encoders:
            if resolution is None:
                continue
            scaled = positions[channels] / resolution
            if noise is not None:
                scaled += noise[channels]
            positions[channels] = np.rint(scaled) * resolution
        return positions

    def _fill(self, positions: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The reading from the reported positions and the plant's state ``x``: a new array, kept
        as :attr:`reading` (so views of an earlier one stay as they were), and a copy returned."""
        n = N_JOINTS
        out = np.empty(4 * n)
        out[:n] = positions[:n]
        out[2 * n : 3 * n] = positions[n:]
        if self.estimates_velocity:
            out[n : 2 * n] = self._estimate[:n]
            out[3 * n :] = self._estimate[n:]
        else:
            out[n : 2 * n] = x[n : 2 * n]
            out[3 * n :] = x[3 * n :]
        self._reading = out
        return out.copy()
