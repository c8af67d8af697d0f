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
from .line import LineModel
from .paths import (
    CirclePath,
    GripperPath,
    LinePath,
    PolylinePath,
    SpiralPath,
    WaypointsPath,
    path_from_dict,
)
from .plan import Plan
from .planners import PLANNERS, load_planner, make_plan, parse_params
from .rotation import rpy_matrix
from .simulate import Simulation, TrackingErrors, simulate, tracking_errors
from .validate import validate

__all__ = [
    "PLANNERS",
    "CirclePath",
    "ConfigError",
    "ConvergenceError",
    "ForwardResult",
    "GripperPath",
    "LimitReport",
    "LineModel",
    "LinePath",
    "Plan",
    "PlatformGeometry",
    "PolylinePath",
    "Simulation",
    "SpiralPath",
    "StewartError",
    "TrackingErrors",
    "Violation",
    "WaypointsPath",
    "WorkspaceError",
    "check_limits",
    "forward_kinematics",
    "gripper_to_payload",
    "inverse_kinematics",
    "leg_vectors",
    "load_planner",
    "make_plan",
    "parse_params",
    "path_from_dict",
    "payload_to_gripper",
    "rpy_matrix",
    "simulate",
    "tracking_errors",
    "validate",
]
