"""What the robot's side publishes, recorded on the robot's host: `tests/test_link_cut.py` runs it there.

    python -m tests.link_probe tcp/198.18.0.2:7447 probe.jsonl     # until SIGTERM or SIGINT

A client of the robot host's router (so it sees what the robot sees whether or not the link to the
operator is up) that writes one JSON line per message, with the wall-clock time it arrived (the
test on the other host compares on the same machine's clock): the robot's pose (stamp, x, y) and
the explorer's belief (stamp, progress).
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time

from common.contract.keys import Keys
from common.contract.messages import ExplorationMap, Pose2D
from common.transport.bus import Bus, BusConfig


def main(endpoint: str, out_path: str) -> int:
    keys = Keys()
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    lock = threading.Lock()
    with open(out_path, "a", buffering=1) as out:
        def write(record: dict) -> None:
            with lock:
                out.write(json.dumps(dict(record, t=time.time())) + "\n")

        bus = Bus(BusConfig(mode="client", connect=[endpoint], listen=[]), "test", "link-probe", keys)
        bus.subscribe_decoded(keys.robot_pose, Pose2D,
                              lambda k, m: write({"key": "pose", "stamp": m.stamp, "x": m.x, "y": m.y}))
        bus.subscribe_decoded(keys.explorer_map, ExplorationMap,
                              lambda k, m: write({"key": "belief", "stamp": m.stamp, "progress": m.progress}))
        write({"key": "ready"})
        stop.wait()
        bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
