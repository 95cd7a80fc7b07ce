"""Robot side of dsbench: the one Robot interface shared by the simulator and real arms."""

from dsbench.robot.base import Robot, SafetyStatus

__all__ = ["Robot", "SafetyStatus"]
