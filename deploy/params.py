"""Parameters of the launcher (`srs launch`, and the launches of `srs demo` and `srs experiments live`), declared once.

A launch file may set them in its ``[launch]`` table (``stall_timeout = 10``, ``start_timeout = 60``),
``srs launch --stall-timeout S`` overrides the file, and ``srs status`` judges "stalled" by the same default.
"""

from common.contract.config import Param, declare

LAUNCH = declare("launch", [
    Param("stall_timeout", 10.0, "s", (0.0, 3600.0), "restart a service whose loop has made no progress (no new "
          "heartbeat) for this long; 0 = off (only services that exit are restarted)"),
    Param("start_timeout", 60.0, "s", (0.0, 3600.0), "restart an srs service that has sent no heartbeat this long "
          "after it started: it hangs before its loop's first turn (a start that never ends), where stall_timeout, "
          "counted from a first heartbeat, cannot see it; longer than a service's wait for the map (30 s); 0 = off"),
    Param("robots", 1, "", (1, 16), "robots of the team: the launch file's per-robot services run once per robot (deploy.team)"),
    Param("people", 1, "", (1, 8), "people of the team: the launch file's per-person services run once per person"),
])
