"""The visualisation's parameters, declared once (section ``[viz]``; `srs config --section viz`): what the
loggers draw, how often, and what the run's Rerun server keeps.
"""

from common.contract.config import Param, declare

VIZ = declare("viz", [
    Param("enabled", True, "", None, "log to Rerun when the launcher provides a server (SRS_RERUN_URL, SRS_RECORDING_ID)"),
    Param("heavy_max_hz", 2.0, "Hz", (0.05, 30.0), "max logging rate of heavy entities: tree, reward and explored images (wall clock)"),
    # 20 Hz looks smooth in the viewer and halves the cost of the 40 Hz sensor stream (bench/bench_viz.py).
    Param("light_max_hz", 20.0, "Hz", (0.1, 1000.0), "max logging rate of poses, scans, tracks, paths, shapes (wall clock)"),
    Param("scalar_max_hz", 10.0, "Hz", (0.1, 1000.0), "max logging rate of each time-series plot (wall clock)"),
    Param("scan_decimation", 2, "", (1, 100), "log every n-th laser beam"),
    Param("tree_max_edges", 5000, "", (1, 1_000_000), "at most this many S-RRT* edges are drawn (evenly subsampled beyond)"),
    Param("footprint_radius", 0.3, "m", (0.05, 5.0), "radius of the drawn robot footprint"),
    Param("server_memory_limit", "1GiB", "", None, "memory the gRPC server keeps for late-joining viewers (oldest data dropped beyond)"),
])
