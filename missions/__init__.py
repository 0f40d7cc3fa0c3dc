"""Mission files: scenario TOML, ROS map_server maps, their generators and the one loader."""

from .errors import MissionError
from .grid import OccupancyGrid
from .loader import Mission, builtin_mission, load_mission
from .schema import MissionConfig

__all__ = ["Mission", "MissionConfig", "MissionError", "OccupancyGrid", "builtin_mission", "load_mission"]
