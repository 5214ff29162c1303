"""stewart-rt: a real-time servo controller for 6-DOF rotary-servo Stewart platforms."""

__version__ = "0.1.0"
