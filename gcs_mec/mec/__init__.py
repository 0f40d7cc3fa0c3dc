"""The networked MEC: MAVLink endpoint, vehicle registry, mission upload client, round coordinator."""
