"""Parameters shared by several services, declared once (the search grid everyone counts on).

The simulator (truth), the explorer (belief), the HMI and the metrics must discretise the map the
same way, so the search grid's parameters live here and not in any one service. Likewise every
service must know the same instruction kinds, so the modules that add kinds are listed here.
"""

from common.contract.config import Param, declare
from common.contract.instructions import load_kind_modules

SEARCH = declare("search", [
    Param("cell", 0.5, "m", (0.1, 5.0), "search-grid cell size"),
    Param("robot_detection_radius", 5.0, "m", (0.5, 50.0), "radius within which the robot sees the object (360°, line of sight)"),
    Param("human_detection_radius", 5.0, "m", (0.5, 50.0), "radius within which the person sees the object (360°, line of sight)"),
])

INSTRUCTIONS = declare("instructions", [
    Param("kinds", [], "", None, "modules that add instruction kinds (each defines KINDS; common.contract.instructions), "
          'e.g. ["tests.kinds.inspect"]; they are imported when the configuration is read', validate=load_kind_modules),
])
