"""Configuration: defaults in code, TOML file, --set overrides; errors name the key and what is allowed."""

from __future__ import annotations

import subprocess
import sys

import pytest

from common.contract.config import REGISTRY, ConfigError, Param, declare, load_config, parse_override, to_toml


@pytest.fixture
def toy_section():
    declare("toy", [
        Param("speed", 0.7, "m/s", (0.0, 2.0), "top speed"),
        Param("beams", 1081, "", (2, 10000), "laser beams"),
        Param("mode", "peer", "", ("peer", "client"), "session mode"),
        Param("enabled", True, "", None, "switch"),
    ])
    yield
    del REGISTRY["toy"]


def test_defaults_file_and_overrides(toy_section, tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[toy]\nspeed = 1.5\nmode = \"client\"\n")
    cfg = load_config(path, ["toy.beams=541", "toy.speed=1"], sections=["toy"])
    assert cfg["toy"] == {"speed": 1.0, "beams": 541, "mode": "client", "enabled": True}
    assert isinstance(cfg["toy"]["speed"], float)


@pytest.mark.parametrize("override, message", [
    ("toy.speed=3.0", r"--set toy.speed=3.0: 3.0 is not allowed; expected a number in \[0.0, 2.0\]"),
    ("toy.beams=1.5", r"expected a whole number in \[2, 10000\]"),
    ("toy.mode=router", r"'router' is not allowed; expected one of 'peer', 'client'"),
    ("toy.enabled=1", r"expected true or false"),
    ("toy.sped=1.0", r"unknown key 'sped' in \[toy\]; known: beams, enabled, mode, speed"),
    ("nosuch.key=1", r"unknown section \[nosuch\]"),
    ("toy.speed=nan", r"nan is not allowed"),
])
def test_bad_values_name_the_key(toy_section, override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(None, [override], sections=["toy"])


def test_bad_file_names_the_file(toy_section, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[toy\nspeed = ")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load_config(path, sections=["toy"])
    path.write_text("[toy]\nbeams = 1\n")
    with pytest.raises(ConfigError, match=r"bad.toml: toy.beams: 1 is not allowed"):
        load_config(path, sections=["toy"])
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "none.toml", sections=["toy"])


def test_override_syntax():
    assert parse_override('bus.connect=["tcp/1.2.3.4:7447"]') == ("bus", "connect", ["tcp/1.2.3.4:7447"])
    assert parse_override("hmi.host=0.0.0.0") == ("hmi", "host", "0.0.0.0")
    with pytest.raises(ConfigError, match="expected section.key=value"):
        parse_override("speed")


def test_toml_output_describes_and_reloads(toy_section, tmp_path):
    text = to_toml(load_config(None, ["toy.speed=0.5"], sections=["toy"]))
    assert "# top speed [m/s]; a number in [0.0, 2.0]; default 0.7" in text
    path = tmp_path / "round.toml"
    path.write_text(text)
    assert load_config(path, sections=["toy"])["toy"]["speed"] == 0.5


def test_srs_config_show_cli():
    out = subprocess.run([sys.executable, "-m", "app.cli", "config", "--show", "--set", "bus.mode=client"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert 'mode = "client"' in out.stdout and "[search]" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "app.cli", "config", "--set", "bus.mode=teleport"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert "bus.mode" in bad.stderr and "'peer', 'client', 'router'" in bad.stderr


def test_a_library_user_gets_the_services_config_without_the_command_line(tmp_path):
    """`services.params.load_config` in a fresh interpreter: every service's section, no argparse, no app/ import."""
    toml = tmp_path / "my.toml"
    toml.write_text("[planner]\nnodes = 3000\n[search]\ncell = 1.0\n")
    script = (
        "import json, sys\n"
        "from services.params import load_config\n"
        f"cfg = load_config({str(toml)!r}, ['planner.nodes=5000', 'explorer.partner_inference=false'])\n"
        "print(json.dumps({'sections': list(cfg), 'nodes': cfg['planner']['nodes'], 'cell': cfg['search']['cell'],\n"
        "                  'inference': cfg['explorer']['partner_inference'],\n"
        "                  'loaded': sorted(m for m in sys.modules if m.split('.')[0] in ('app', 'experiments'))}))\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    import json

    got = json.loads(out.stdout)
    assert got["sections"] == ["bus", "search", "sim", "tracker", "explorer", "planner", "hmi", "bridge", "viz"]
    assert (got["nodes"], got["cell"], got["inference"]) == (5000, 1.0, False)  # defaults < file < overrides
    assert got["loaded"] == [], "loading config needs neither the command line (app/) nor the experiments"
    # The command line reads the same sections, plus the experiment runner's own.
    shown = subprocess.run([sys.executable, "-m", "app.cli", "config", "--show"], capture_output=True, text=True,
                           timeout=60)
    assert shown.returncode == 0, shown.stderr
    assert [line[1:-1] for line in shown.stdout.splitlines() if line.startswith("[")] == [*got["sections"], "experiment"]
