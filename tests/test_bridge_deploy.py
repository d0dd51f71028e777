"""deploy/robot.toml: a valid launch file whose every command is a valid `srs` command line."""

from __future__ import annotations

import argparse
from pathlib import Path

from deploy.launch import read_launch_file
from services.bridge.map_server import add_map_serve_parser

ROBOT_TOML = Path(__file__).resolve().parents[1] / "deploy" / "robot.toml"


def test_robot_launch_file_places_services_and_parses(monkeypatch, tmp_path):
    from tests.secure_helpers import secure_folder

    monkeypatch.setenv("SRS_MAP", "/maps/lab.yaml")
    monkeypatch.setenv("SRS_OPERATOR_HOST", "192.168.1.20")
    monkeypatch.setenv("SRS_CMD_VEL_STAMPED", "true")
    folder = secure_folder(tmp_path, ROBOT_TOML, monkeypatch)
    plan = read_launch_file(ROBOT_TOML)
    assert plan.hosts["robot"].listen == ["tls/0.0.0.0:7447"]  # where rmw_zenoh nodes connect by default
    assert plan.hosts["robot"].connect == ["tls/192.168.1.20:7448"]
    # The robot's ROS 2 nodes connect with the robot role; the laptop holds no key of the robot's services.
    assert "robot.json5" in (folder / "robot.files").read_text().split()
    assert not {"bridge.key", "planner.key", "robot.key"} & set((folder / "operator.files").read_text().split())
    placed = {s.name: s.host for s in plan.services}
    assert placed == {"bridge": "robot", "map": "robot", "tracker": "robot", "explorer": "robot", "planner": "robot",
                      "hmi": "operator"}
    assert "sim" not in placed

    from app.cli import build_parser, effective_config

    parser = build_parser()
    map_parser = argparse.ArgumentParser(prog="srs map")
    add_map_serve_parser(map_parser.add_subparsers())
    for service in plan.services:
        args = service.argv[service.argv.index("app.cli") + 1:]
        assert "--set" in args and "bus.use_sim_time=false" in args  # no simulator clock on a robot
        if args[:2] == ["map", "serve"]:  # the `srs map` group adds `serve` from services.bridge.map_server
            parsed = map_parser.parse_args(args[1:])
            assert parsed.map == "/maps/lab.yaml"
        else:
            parsed = parser.parse_args(args)
        cfg = effective_config(parsed)  # every --set names a real parameter with an allowed value
        assert cfg["bus"]["use_sim_time"] is False
        assert cfg["bus"]["zenoh_config"] == str(folder / f"{service.name}.json5")  # its own identity
        if service.name == "bridge":
            assert cfg["bridge"]["cmd_vel_stamped"] is True and cfg["bridge"]["domain_id"] == 0
