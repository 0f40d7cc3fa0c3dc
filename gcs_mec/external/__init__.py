"""Standard MAVLink vehicles (ArduPilot, PX4, MAVSDK servers) guided by the MEC.

The MEC runs the onboard PSO step on their behalf (``uav_firmware_sim.brain``) and speaks
only common.xml to them: position setpoints in guided/offboard, mode changes through each
autopilot's custom modes, detours as ordinary missions.
"""

from .adapter import AgentStatus, ExternalAgent, GuidanceConfig
from .fleet import ExternalFleet, SharedTwin

__all__ = ["AgentStatus", "ExternalAgent", "ExternalFleet", "GuidanceConfig", "SharedTwin"]
