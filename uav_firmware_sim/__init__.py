"""Simulated UAV autopilots speaking MAVLink 2, and their onboard swarm brain."""
