"""dsbench on a real UR5e: the ur_rtde backend, the safety envelope, target streams and the hardware commands."""

__version__ = "0.1.0"
