"""The control loop that executes a pose DS on a :class:`dsbench.robot.Robot` (sim or real UR5e)."""

from dsbench.control.loop import ControlLoop, Cycle, Limits, Trace
from dsbench.control.safety import AccelerationLimit, KinematicGuard, SafetyHook, SafetyStop, SpeedLimit
from dsbench.control.target import FilterConfig, TargetEstimator

__all__ = ["AccelerationLimit", "ControlLoop", "Cycle", "FilterConfig", "KinematicGuard", "Limits", "SafetyHook", "SafetyStop",
           "SpeedLimit", "TargetEstimator", "Trace"]
