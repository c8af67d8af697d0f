"""Kinematics and trajectory planning of the Nguyen–Antrazi Stewart-platform end-effector."""

from .errors import ConfigError, ConvergenceError, StewartError, WorkspaceError
from .geometry import PlatformGeometry
from .kinematics import (
    ForwardResult,
    LimitReport,
    Violation,
    check_limits,
    forward_kinematics,
    gripper_to_payload,
    inverse_kinematics,
    leg_vectors,
    payload_to_gripper,
)
from .rotation import rpy_matrix

__all__ = [
    "ConfigError",
    "ConvergenceError",
    "ForwardResult",
    "LimitReport",
    "PlatformGeometry",
    "StewartError",
    "Violation",
    "WorkspaceError",
    "check_limits",
    "forward_kinematics",
    "gripper_to_payload",
    "inverse_kinematics",
    "leg_vectors",
    "payload_to_gripper",
    "rpy_matrix",
]
