"""Simulated UAV autopilots (PX4-flavoured MAVLink 2): kinematics, modes, mission and
parameter protocols, telemetry, and the onboard app interface."""

from .app import NullApp, VehicleApp
from .clock import LockstepClock, ManualClock, SimClock
from .link import LinkUrl, LinkUrlError, UdpLink
from .vehicle import SimVehicle

__all__ = ["LinkUrl", "LinkUrlError", "ManualClock", "NullApp", "SimClock", "SimVehicle", "UdpLink", "VehicleApp"]
