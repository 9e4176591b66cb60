"""Inverse kinematics of the tool frame with Pinocchio, along a path, on one continuous branch.

Each pose is solved by damped Gauss-Newton on SE(3) (the error is log6 of the tool frame's
placement relative to the target, in the tool frame), warm-started from the previous sample so
the solution stays on the branch of the initial guess. The solver itself is unconstrained;
joint limits are checked on the result, with a margin, so a violation is reported (joint, value,
limit, target) instead of being hidden by clamping.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from fjrc_sim.config import ParameterReader
from fjrc_sim.robot import FlexibleJointRobot


class IkError(ValueError):
    """No acceptable joint solution for a requested tool pose."""


class UnreachableError(IkError):
    """The solver did not reach the target pose (out of reach or at a singularity)."""


class JointLimitError(IkError):
    """A solution or the reference through it violates a joint position or velocity limit."""


class BranchJumpError(IkError):
    """Consecutive solutions are further apart than the joint speed limits allow."""


@dataclass(frozen=True)
class IkSettings:
    """Convergence and limit settings of the tool IK."""

    position_tolerance_m: float
    orientation_tolerance_rad: float
    max_iterations: int
    damping: float  # Levenberg-Marquardt term added to J J^T (m^2, rad^2)
    position_margin_rad: float  # required distance from each joint's position limits
    initial_guess_rad: np.ndarray  # (6,) picks the branch for the first pose

    @classmethod
    def from_parameters(cls, read: ParameterReader, prefix: str = "trajectory.ik.") -> "IkSettings":
        return cls(
            position_tolerance_m=read.number(prefix + "position_tolerance_m", positive=True),
            orientation_tolerance_rad=read.number(prefix + "orientation_tolerance_rad", positive=True),
            max_iterations=read.integer(prefix + "max_iterations", minimum=1),
            damping=read.number(prefix + "damping", non_negative=True),
            position_margin_rad=read.number(prefix + "position_margin_rad", non_negative=True),
            initial_guess_rad=read.vector(prefix + "initial_guess_rad", 6),
        )


def _format_point(position_m: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:.4f}" for x in position_m) + ") m"


class ToolIk:
    """IK of ``robot``'s tool frame. Holds its own Pinocchio data (one instance per user)."""

    def __init__(self, robot: FlexibleJointRobot, settings: IkSettings) -> None:
        self.robot = robot
        self.settings = settings
        self._model = robot.model
        self._data = robot.model.createData()
        self._frame = robot.tool_frame_id
        self._names = list(robot.description.joint_names)

    def pose_error(self, q: np.ndarray, target: pin.SE3) -> np.ndarray:
        """(6,) log6 of the target seen from the tool frame at ``q``: linear (m) then angular (rad)."""
        pin.framesForwardKinematics(self._model, self._data, q)
        return pin.log6(self._data.oMf[self._frame].actInv(target)).vector

    def solve(self, target: pin.SE3, q_guess: np.ndarray, label: str = "") -> np.ndarray:
        """Joint positions (6,) rad putting the tool frame at ``target``, starting from ``q_guess``.

        Raises :class:`UnreachableError` (naming the target and the residual) if the tolerances
        are not met within ``max_iterations``, :class:`JointLimitError` if the solution is within
        ``position_margin_rad`` of a position limit. ``label`` (e.g. "at t = 1.2 s") goes into
        the messages.
        """
        s = self.settings
        q = np.array(q_guess, dtype=float)
        damping = s.damping * np.eye(6)
        for _ in range(s.max_iterations):
            error = self.pose_error(q, target)
            if np.linalg.norm(error[:3]) <= s.position_tolerance_m and np.linalg.norm(error[3:]) <= s.orientation_tolerance_rad:
                break
            # Jacobian of the error: d log6(oMf^-1 T) = -Jlog6(T^-1 oMf) J_local dq.
            jacobian = pin.computeFrameJacobian(self._model, self._data, q, self._frame, pin.LOCAL)
            jacobian = -pin.Jlog6(self._data.oMf[self._frame].actInv(target).inverse()) @ jacobian
            step = -jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + damping, error)
            q = pin.integrate(self._model, q, step)
        else:
            error = self.pose_error(q, target)
            if np.linalg.norm(error[:3]) > s.position_tolerance_m or np.linalg.norm(error[3:]) > s.orientation_tolerance_rad:
                raise UnreachableError(
                    f"tool target {_format_point(target.translation)}{label} is unreachable: after "
                    f"{s.max_iterations} iterations the tool is still {np.linalg.norm(error[:3]):.3g} m and "
                    f"{np.linalg.norm(error[3:]):.3g} rad away (q = {np.round(q, 4).tolist()})"
                )
        self.check_position_limits(q, f"for tool target {_format_point(target.translation)}{label}")
        return q

    def check_position_limits(self, q: np.ndarray, context: str) -> None:
        """Raise :class:`JointLimitError` naming the first joint of ``q`` within the margin of a limit."""
        margin = self.settings.position_margin_rad
        lower = self._model.lowerPositionLimit + margin
        upper = self._model.upperPositionLimit - margin
        for i, name in enumerate(self._names):
            if not lower[i] <= q[i] <= upper[i]:
                side, limit = ("lower", self._model.lowerPositionLimit[i]) if q[i] < lower[i] else (
                    "upper",
                    self._model.upperPositionLimit[i],
                )
                raise JointLimitError(
                    f"{name} = {q[i]:.4f} rad {context} is within {margin} rad of (or beyond) its "
                    f"{side} position limit {limit:.4f} rad"
                )

    def solve_path(self, times_s: np.ndarray, positions_m: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """Solutions (N, 6) for the tool at ``positions_m`` (N, 3) with fixed ``rotation`` (3, 3).

        Each pose is warm-started from the previous solution (the first from the initial guess).
        A joint that moves between consecutive samples more than its speed limit allows in the
        time between them raises :class:`BranchJumpError`: either the branch jumped or the path
        asks for more speed than the joint has.
        """
        times_s = np.asarray(times_s, dtype=float)
        velocity_limit = self._model.velocityLimit
        solutions = np.empty((times_s.size, 6))
        q = self.settings.initial_guess_rad
        for k, (t, position) in enumerate(zip(times_s, positions_m)):
            label = f" at t = {t:.3f} s"
            q_next = self.solve(pin.SE3(rotation, np.asarray(position, dtype=float)), q, label)
            if k > 0:
                allowed = velocity_limit * (t - times_s[k - 1])
                step = np.abs(q_next - q)
                worst = int(np.argmax(step / allowed))
                if step[worst] > allowed[worst]:
                    raise BranchJumpError(
                        f"{self._names[worst]} moves {step[worst]:.4f} rad between t = {times_s[k - 1]:.3f} s "
                        f"and{label}, more than its speed limit {velocity_limit[worst]:.3f} rad/s allows: "
                        f"the IK left its branch or the path is too fast there"
                    )
            solutions[k] = q = q_next
        return solutions
