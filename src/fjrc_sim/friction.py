"""Motor-side friction of each axis: Coulomb, Stribeck and viscous, with a smooth sign.

The motor equation (2) of :mod:`fjrc_sim.plant` gains one torque per axis,

    J theta'' + D theta' + tau_f(theta') + K (theta - q) = tau,

    tau_f(w) = (Fc + (Fs - Fc) exp(-(w / ws)^2)) tanh(w / w_eps) + Fv w,    w = theta'

in the plant's link-side units: theta is the motor position reflected through the gear, so
tau_f is the friction torque of motor and reducer as the link side sees it (Nm), w a link-side
rate (rad/s) and Fv in Nm s/rad. Fc is the Coulomb level, Fs >= Fc the static (breakaway) level
it falls from over the Stribeck velocity ws, Fv a viscous term on top of the D the controller
knows. The controller knows none of it.

Why a smooth sign
-----------------
Coulomb friction switches sign with w. A switching sign (sign(w)) makes the right-hand side
discontinuous at w = 0: RK4 at a fixed step assumes a smooth solution, and every reversal
would cost it its order (an error of the size of the step's jump, at every reversal, that no
step size removes cheaply), and a motor at rest under a small net torque would chatter from
one sign to the other every sub-step. ``tanh(w / w_eps)`` is smooth: the equation stays an
ODE RK4 integrates to its order. Its price is stiffness: near w = 0 the friction torque rises
with slope d tau_f / dw = Fs / w_eps (+ Fv), so the motor equation has a fast real pole at
about (Fs / w_eps) / J per axis (2.25e6 Nm s/rad over J = 242 kg m^2, 9.3e3 /s, for Fs = 225 Nm
and w_eps = 1e-4 rad/s). That pole, not the elastic modes, can set the RK4 sub-steps
(:func:`fjrc_sim.modes.friction_substeps`, :attr:`FrictionModel.max_slope_nm_s_per_rad`): the
smaller w_eps, the more of them.

Creep at rest: below the breakaway torque the motor does not stick exactly. A net torque
|tau_net| < Fs (everything but friction on the motor) is balanced at the velocity where
tau_f(w) = tau_net; with |w| << ws that is w = w_eps atanh(tau_net / Fs), a creep of the order
of w_eps (0.55 w_eps at half the breakaway torque) that grows without bound only as the torque
approaches Fs. w_eps is thus the slowest speed the model tells apart from rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from fjrc_msgs_bridge.parameters import ParameterError, ParameterReader

# The friction.* parameters of fjrc_sim, the per-axis ones in FrictionModel's field order
PARAMETER_PREFIX = "friction."
DEFAULT_STRIBECK_VELOCITY_RAD_S = 0.05
DEFAULT_SIGN_VELOCITY_RAD_S = 1.0e-4


@dataclass(frozen=True)
class FrictionModel:
    """tau_f of the module docstring, per axis: (n,) arrays in Nm, rad/s, Nm s/rad; w_eps in rad/s."""

    coulomb_nm: np.ndarray  # Fc >= 0
    static_nm: np.ndarray  # Fs >= Fc
    stribeck_velocity_rad_s: np.ndarray  # ws > 0
    viscous_nm_s_per_rad: np.ndarray  # Fv >= 0
    sign_velocity_rad_s: float  # w_eps > 0, the smooth sign's width

    def __post_init__(self) -> None:
        arrays = {}
        for field in fields(self)[:4]:
            value = np.array(getattr(self, field.name), dtype=float)
            if value.ndim != 1 or not np.all(np.isfinite(value)):
                raise ValueError(f"FrictionModel: '{field.name}' must be a finite (n,) array, got {value!r}")
            value.flags.writeable = False
            arrays[field.name] = value
            object.__setattr__(self, field.name, value)
        sizes = {value.size for value in arrays.values()}
        if len(sizes) != 1:
            raise ValueError(f"FrictionModel: the per-axis arrays differ in size: {sorted(sizes)}")
        w_eps = float(self.sign_velocity_rad_s)
        object.__setattr__(self, "sign_velocity_rad_s", w_eps)
        fc, fs = arrays["coulomb_nm"], arrays["static_nm"]
        for name, bad in (
            ("coulomb_nm", np.any(fc < 0.0)),
            ("static_nm", np.any(fs < fc)),
            ("stribeck_velocity_rad_s", np.any(arrays["stribeck_velocity_rad_s"] <= 0.0)),
            ("viscous_nm_s_per_rad", np.any(arrays["viscous_nm_s_per_rad"] < 0.0)),
            ("sign_velocity_rad_s", not (math.isfinite(w_eps) and w_eps > 0.0)),
        ):
            if bad:
                raise ValueError(
                    f"FrictionModel: '{name}' out of range ({_RANGES[name]}): {getattr(self, name)}"
                )

    @classmethod
    def none(cls, n: int = 6) -> FrictionModel:
        """No friction on any of ``n`` axes (the ideal plant)."""
        zeros, stribeck = np.zeros(n), np.full(n, DEFAULT_STRIBECK_VELOCITY_RAD_S)
        return cls(zeros, zeros, stribeck, zeros, DEFAULT_SIGN_VELOCITY_RAD_S)

    @classmethod
    def from_parameters(cls, read: ParameterReader, n: int, prefix: str = PARAMETER_PREFIX) -> FrictionModel:
        """The ``friction.*`` parameters (or those under another ``prefix``, e.g. the controller's
        ``friction_compensation.``; each one number or a list of ``n``; ``sign_velocity_rad_s`` one
        number), defaults: no friction. A value out of range is a ParameterError naming its key."""
        key = {name: prefix + name for name in _RANGES}
        coulomb = read.vector(key["coulomb_nm"], n, default=[0.0] * n, non_negative=True)
        static = read.vector(key["static_nm"], n, default=[0.0] * n, non_negative=True)
        stribeck = read.vector(
            key["stribeck_velocity_rad_s"], n, default=[DEFAULT_STRIBECK_VELOCITY_RAD_S] * n, positive=True
        )
        viscous = read.vector(key["viscous_nm_s_per_rad"], n, default=[0.0] * n, non_negative=True)
        sign = read.number(key["sign_velocity_rad_s"], DEFAULT_SIGN_VELOCITY_RAD_S, positive=True)
        low = np.flatnonzero(static < coulomb)
        if low.size:
            raise ParameterError(
                f"'{key['static_nm']}' must be >= '{key['coulomb_nm']}' on every axis (the static friction "
                f"is the breakaway level Coulomb friction falls to): axes {(low + 1).tolist()} have "
                f"{static[low].tolist()} < {coulomb[low].tolist()}"
            )
        return cls(coulomb, static, stribeck, viscous, sign)

    @property
    def is_zero(self) -> bool:
        """No friction at all (Fc = Fs = Fv = 0 on every axis): the plant without a tau_f term."""
        return not (np.any(self.coulomb_nm) or np.any(self.static_nm) or np.any(self.viscous_nm_s_per_rad))

    def torque(self, w: np.ndarray) -> np.ndarray:
        """tau_f(w) (Nm) at motor rates ``w`` (rad/s, link side), (n,) or (..., n)."""
        w = np.asarray(w, dtype=float)
        fc, fs = self.coulomb_nm, self.static_nm
        ratio = w / self.stribeck_velocity_rad_s
        return (fc + (fs - fc) * np.exp(-(ratio * ratio))) * np.tanh(
            w / self.sign_velocity_rad_s
        ) + self.viscous_nm_s_per_rad * w

    @property
    def max_slope_nm_s_per_rad(self) -> np.ndarray:
        """max over w of |d tau_f / dw| per axis (n,), Nm s/rad: Fs / w_eps + Fv, the slope at
        w = 0 (it sets the stiff pole the RK4 sub-steps must resolve).

        d tau_f / dw = g(w) sech^2(w / w_eps) / w_eps + g'(w) tanh(w / w_eps) + Fv with
        g = Fc + (Fs - Fc) exp(-(w / ws)^2) <= Fs and g'(w) tanh(w / w_eps) <= 0: at most
        Fs / w_eps + Fv, reached at w = 0. And as |tanh x| <= |x|, the Stribeck fall's term is
        at least -(Fs - Fc) 2 u exp(-u) / w_eps (u = (w / ws)^2), at least -(2 / e) (Fs - Fc) / w_eps:
        the slope is never as steep downwards as it is at rest."""
        return self.static_nm / self.sign_velocity_rad_s + self.viscous_nm_s_per_rad

    def kernel_arguments(self) -> dict[str, np.ndarray | float]:
        """Keyword arguments of ``fjrc_kernel.FlexibleJointStep.set_friction``."""
        return {
            "coulomb_nm": np.ascontiguousarray(self.coulomb_nm),
            "static_nm": np.ascontiguousarray(self.static_nm),
            "stribeck_velocity_rad_s": np.ascontiguousarray(self.stribeck_velocity_rad_s),
            "viscous_nm_s_per_rad": np.ascontiguousarray(self.viscous_nm_s_per_rad),
            "sign_velocity_rad_s": self.sign_velocity_rad_s,
        }


# What each field must be, for the errors
_RANGES = {
    "coulomb_nm": "Fc >= 0",
    "static_nm": "Fs >= Fc",
    "stribeck_velocity_rad_s": "ws > 0",
    "viscous_nm_s_per_rad": "Fv >= 0",
    "sign_velocity_rad_s": "w_eps > 0",
}
