"""`srs secure init` and its policy: least privilege from the key registry, real certificates, real routers.

The whole system under deploy/secure.toml is tested in tests/test_secure_launch.py; here the policy
is checked against what the cores really publish and read, the folder's files against what they
claim, and two hosts' routers (deploy/two-hosts.toml, in-process, loopback) against what crosses them.
"""

from __future__ import annotations

import argparse
import json
import stat
import subprocess
import sys
import time

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import NameOID

from common.contract.keys import Keys, key_matches
from common.transport.bus import BusConfig, open_router
from common.transport.net import free_tcp_port
from deploy.launch import LaunchError, read_launch_file
from deploy.secure import SecureError, init
from deploy.secure_policy import IDENTITIES, PolicyError, holders, identity_rights
from tests.secure_helpers import REPO, Witness, secure_folder, session, shipped_with_ports, try_put

KEYS = Keys()


def _who(rights, verb: str, key: str) -> set[str]:
    return {i for i in IDENTITIES if any(key_matches(k, key) or k == key for k in rights[i][verb])}


def test_policy_gives_each_command_to_whom_the_issue_says():
    rights = identity_rights(KEYS)
    assert _who(rights, "publish", KEYS.robot_cmd_vel) == {"planner"}
    for key in (KEYS.human_cmd_vel, KEYS.hmi_instruction, KEYS.hmi_instructions):
        assert _who(rights, "publish", key) == {"hmi", "participant"}, key
    assert _who(rights, "publish", KEYS.planner_estop) == {"hmi"}  # a put that latches can also release
    assert _who(rights, "serve", KEYS.sim_control) == {"sim"}
    assert _who(rights, "query", KEYS.sim_control) == {"hmi", "launcher"}
    assert _who(rights, "publish", KEYS.tracker_partner) == {"hmi", "operator"}
    for verb in ("publish", "serve"):
        assert not rights["observer"][verb], f"the observer may {verb} {rights['observer'][verb]}"
    assert {k for k in rights["operator"]["publish"]} == {KEYS.tracker_partner}
    # Each identity declares its liveliness token under its own name only.
    assert rights["planner"]["token"] == {"srs/@alive/planner/*"}
    assert "srs/@alive/sim/*" not in rights["observer"]["token"]
    # The robot's ROS side is the bridge's and the robot role's only.
    assert _who(rights, "publish", "0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_x") == {"bridge", "robot"}


def test_a_name_the_policy_does_not_know_is_an_error():
    assert holders("sim or bridge", "published by", "k") == {"sim", "bridge"}
    with pytest.raises(PolicyError, match="'robot arm' is not a known identity"):
        holders("planner, robot arm", "used by", "srs/x")


def test_cores_publish_read_and_answer_only_what_their_identity_may():
    """A 40 s plaza episode in-process with every core: what each really does is within its rights."""
    from app.cli import effective_config
    from common.runtime import LocalRunner
    from common.world.map_source import search_grid_for
    from common.world.maps import load_map
    from services.bridge.core import BridgeCore
    from services.explorer.core import ExplorerCore
    from services.hmi.core import HmiCore
    from services.hmi.participant import ParticipantCore
    from services.planner.core import PlannerCore
    from services.sim.core import SimCore
    from services.tracker.core import TrackerCore

    cfg = effective_config(argparse.Namespace(config=None, overrides=["explorer.persist=false", "sim.world=plaza"]))
    grid = load_map("plaza")
    search = search_grid_for(grid, cfg["search"])
    sim = SimCore(grid, search, cfg["sim"], cfg["search"], KEYS)
    cores = {"sim": sim, "tracker": TrackerCore(cfg["tracker"], KEYS, grid=grid),
             "explorer": ExplorerCore(search, KEYS, cfg["explorer"], cfg["search"]),
             "planner": PlannerCore(grid, search, KEYS, cfg["planner"]),
             "participant": ParticipantCore(grid, search, KEYS, cfg["hmi"], level=3, seed=1,
                                            detection_radius=cfg["search"]["human_detection_radius"])}
    published: dict[str, set[str]] = {name: set() for name in cores}
    for name, core in cores.items():
        for method in ("tick", "on_message"):
            def recording(*args, _f=getattr(core, method), _name=name):
                out = _f(*args)
                published[_name].update(key for key, _ in out)
                return out
            setattr(core, method, recording)
    assert sim.reset(origin="A", seed=1, setup="collab_l3", mode="task", timeout=600)[0]
    LocalRunner(list(cores.values())).run(until=40.0, dt=1.0 / cfg["sim"]["physics_hz"])
    hmi = HmiCore(grid, search, KEYS, cfg["hmi"], detection_radius=cfg["search"]["human_detection_radius"])
    hmi_out = hmi.command(0.3, 0.0, 1.0) + hmi.estop(True, 1.0) + hmi.estop(False, 2.0)
    published["hmi"] = {key for key, _ in hmi_out}
    cores["hmi"] = hmi
    cores["bridge"] = BridgeCore(cfg["bridge"], KEYS)

    rights = identity_rights(KEYS)

    def allowed(identity: str, verb: str, key: str) -> bool:
        return any(key_matches(k, key) or k == key for k in rights[identity][verb])

    assert published["planner"] >= {KEYS.robot_cmd_vel} and published["participant"] >= {KEYS.hmi_instruction}
    for name, keys in published.items():
        denied = sorted(k for k in keys if not allowed(name, "publish", k))
        assert not denied, f"{name} publishes {denied} but the policy does not let it"
    for name, core in cores.items():
        for sub in core.subscriptions:
            assert allowed(name, "subscribe", sub.key), f"{name} subscribes {sub.key}"
            if sub.fetch_latest:
                assert allowed(name, "query", sub.key), f"{name} fetches the latest {sub.key}"
        for q in getattr(core, "queryables", []):
            assert allowed(name, "serve", q.key), f"{name} answers {q.key}"
        for expr in core.liveliness:
            assert allowed(name, "watch", expr), f"{name} watches {expr}"
    assert cores["sim"].liveliness == [KEYS.alive("planner", "r1")] == cores["bridge"].liveliness


def test_secure_init_writes_keys_configs_and_refuses_to_overwrite(tmp_path, monkeypatch):
    launch = shipped_with_ports(tmp_path, "two-hosts.toml", {7447: 7447, 7448: 7448})
    folder = tmp_path / "secure"
    monkeypatch.setenv("SRS_SECURE_DIR", str(folder))
    plan = read_launch_file(launch, check_files=False)
    files = init(folder, plan, {"robot": ["192.168.1.10", "robot.lan"]}, KEYS)
    assert set(files) == {"robot", "operator"}
    # Least exposure: the operator station gets the HMI's key, never the planner's.
    assert "hmi.key" in files["operator"] and "planner.key" not in files["operator"]
    assert "planner.key" in files["robot"] and "hmi.key" not in files["robot"] and "ca.key" not in files["robot"]
    assert (folder / "operator.files").read_text().split() == files["operator"]
    for name in ("ca.key", "planner.key", "planner.json5", "users-robot.txt", "router-robot.json5"):
        assert stat.S_IMODE((folder / name).stat().st_mode) == 0o600, name
    cert = x509.load_pem_x509_certificate((folder / "planner.pem").read_bytes())
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "planner"
    router = x509.load_pem_x509_certificate((folder / "router-robot.pem").read_bytes())
    names = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {str(ip) for ip in names.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "::1", "192.168.1.10"}
    assert set(names.get_values_for_type(x509.DNSName)) == {"localhost", "robot.lan"}
    # The page's HTTPS certificate: on the host serving it, for the names of that host, a server's.
    assert {"page-operator.pem", "page-operator.key"} <= set(files["operator"]) and not (folder / "page-robot.pem").exists()
    assert stat.S_IMODE((folder / "page-operator.key").stat().st_mode) == 0o600
    page = x509.load_pem_x509_certificate((folder / "page-operator.pem").read_bytes())
    assert x509.oid.ExtendedKeyUsageOID.SERVER_AUTH in page.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert {str(ip) for ip in page.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
            .get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "::1"}
    users = {line.split(":")[0] for line in (folder / "users-operator.txt").read_text().split()}
    assert users == {"hmi", "operator", "observer", "launcher", "router-robot"}
    profile = (folder / "planner.json5").read_text()
    assert '"mode": "client"' in profile and '"tls/127.0.0.1:7447"' in profile and "ca.key" not in profile
    with pytest.raises(SecureError, match="already holds a CA"):
        init(folder, plan, {}, KEYS)
    with pytest.raises(SecureError, match="not a host"):
        init(tmp_path / "other", plan, {"laptop": ["10.0.0.1"]}, KEYS)
    # The launch file now parses (its routers' configs exist) and needs each part started on its host.
    plan = read_launch_file(launch)
    assert plan.hosts["robot"].listen == ["tls/0.0.0.0:7447"]
    from deploy.launch import Launcher

    with pytest.raises(LaunchError, match="--host"):
        Launcher(plan)


def test_secure_init_command_and_launch_file_errors(tmp_path, monkeypatch):
    monkeypatch.delenv("SRS_SECURE_DIR", raising=False)
    folder = tmp_path / "s"
    done = subprocess.run([sys.executable, "-m", "app.cli", "secure", "init", str(folder)], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert f"SRS_SECURE_DIR={folder} srs launch" in done.stdout and (folder / "router-local.json5").is_file()
    again = subprocess.run([sys.executable, "-m", "app.cli", "secure", "init", str(folder)], cwd=REPO,
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "already holds a CA" in again.stderr
    plain = tmp_path / "plain.toml"  # a service without an identity of its own
    plain.write_text('[hosts.h]\nlisten = ["tls/127.0.0.1:1"]\n[[services]]\nname = "sim"\ncommand = ["sim"]\n')
    bad = subprocess.run([sys.executable, "-m", "app.cli", "secure", "init", str(tmp_path / "t"), "--launch", str(plain)],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "service sim has no --set bus.zenoh_config" in bad.stderr
    with pytest.raises(LaunchError, match="SRS_SECURE_DIR is not set"):
        read_launch_file(REPO / "deploy" / "secure.toml")
    monkeypatch.setenv("SRS_SECURE_DIR", str(tmp_path / "empty"))
    with pytest.raises(LaunchError, match="router-local.json5 not found"):
        read_launch_file(REPO / "deploy" / "secure.toml")


def test_a_profile_holds_unless_a_parameter_says_otherwise(tmp_path, monkeypatch):
    folder = secure_folder(tmp_path, REPO / "deploy" / "secure.toml", monkeypatch)
    conf = BusConfig(zenoh_config=str(folder / "observer.json5")).zenoh()  # bus.* defaults: peer, tcp/127.0.0.1:7447
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tls/127.0.0.1:7447"]
    assert json.loads(conf.get_json("transport/link/tls/root_ca_certificate")) == str(folder / "ca.pem")
    moved = BusConfig(zenoh_config=str(folder / "observer.json5"), connect=["tls/127.0.0.1:40000"]).zenoh()
    assert json.loads(moved.get_json("connect/endpoints")) == ["tls/127.0.0.1:40000"]  # the launcher's --set wins
    plain = BusConfig().zenoh()
    assert json.loads(plain.get_json("mode")) == "peer" and json.loads(plain.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]


def test_two_hosts_routers_pass_what_the_policy_allows_and_nothing_else(tmp_path, monkeypatch):
    """deploy/two-hosts.toml's two routers, in-process on loopback, each with its own host's identities."""
    robot_port, operator_port = free_tcp_port(), free_tcp_port()
    launch = shipped_with_ports(tmp_path, "two-hosts.toml", {7447: robot_port, 7448: operator_port})
    folder = secure_folder(tmp_path, launch, monkeypatch)
    robot_ep, operator_ep = f"tls/127.0.0.1:{robot_port}", f"tls/127.0.0.1:{operator_port}"
    routers = [open_router([robot_ep], str(folder / "router-robot.json5"), connect=[operator_ep]),
               open_router([operator_ep], str(folder / "router-operator.json5"), connect=[robot_ep])]
    sessions = []
    try:
        deadline = time.monotonic() + 10
        while not list(routers[0].info.routers_zid()) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert list(routers[0].info.routers_zid()), "the routers joined each other over mutual TLS"
        sim, planner = session(folder / "sim.json5", robot_ep), session(folder / "planner.json5", robot_ep)
        hmi, observer = session(folder / "hmi.json5", operator_ep), session(folder / "observer.json5", operator_ep)
        sessions += [sim, planner, hmi, observer]
        assert None not in sessions
        assert session(folder / "hmi.json5", robot_ep) is None, "the HMI is not placed on the robot's router"
        assert session(folder / "planner.json5", operator_ep) is None, "nor the planner on the operator's"

        # The simulator may listen to the two commands only (a wildcard subscription would be refused).
        walks, drives = Witness(sim, KEYS.human_cmd_vel), Witness(sim, KEYS.robot_cmd_vel)
        at_hmi = Witness(hmi, KEYS.robot_pose)
        control = sim.declare_queryable(KEYS.sim_control, lambda q: q.reply(KEYS.sim_control, b"ok"))
        token = sim.liveliness().declare_token(KEYS.alive("sim", "r1"))
        time.sleep(0.5)
        try_put(sim, KEYS.robot_pose, b"pose", times=5)
        try_put(hmi, KEYS.human_cmd_vel, b"hmi walks", times=5)
        try_put(hmi, KEYS.robot_cmd_vel, b"hmi drives", times=5)
        try_put(observer, KEYS.human_cmd_vel, b"observer walks", times=5)
        try_put(planner, KEYS.robot_cmd_vel, b"planner drives", times=5)
        assert at_hmi.payloads(KEYS.robot_pose), "the robot's pose reaches the operator station"
        assert set(walks.payloads()) == {b"hmi walks"}
        assert set(drives.payloads()) == {b"planner drives"}
        assert [r.ok is not None for r in hmi.get(KEYS.sim_control, timeout=2.0)] == [True]
        assert not [r for r in observer.get(KEYS.sim_control, timeout=1.0) if r.ok is not None]
        assert [str(r.ok.key_expr) for r in observer.liveliness().get(KEYS.alive_all, timeout=2.0) if r.ok] == \
            ["srs/@alive/sim/r1"]
        control.undeclare()
        token.undeclare()

        # A compromised operator station (its router's access control switched off, someone holding
        # the planner's identity there): the robot's router still refuses its cmd_vel.
        routers[1].close()
        loose = folder / "router-operator-loose.json5"
        text = json.loads("\n".join(l for l in (folder / "router-operator.json5").read_text().splitlines()
                                    if not l.startswith("//")))
        text["access_control"]["enabled"] = False
        (folder / "users-operator.txt").write_text((folder / "users-operator.txt").read_text()
                                                  + (folder / "users-robot.txt").read_text())
        loose.write_text(json.dumps(text))
        routers[1] = open_router([operator_ep], str(loose), connect=[robot_ep])
        intruder = session(folder / "planner.json5", operator_ep)
        sessions.append(intruder)
        assert intruder is not None
        deadline = time.monotonic() + 10
        while not list(routers[1].info.routers_zid()) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        try_put(intruder, KEYS.robot_cmd_vel, b"stolen laptop drives", times=10)
        try_put(intruder, KEYS.human_cmd_vel, b"stolen laptop walks", times=10)
        assert b"stolen laptop walks" in walks.payloads(), "the link is up again (the HMI's rights pass)"
        assert set(drives.payloads()) == {b"planner drives"}
    finally:
        for s in sessions:
            if s is not None:
                s.close()
        for r in routers:
            r.close()


def _profile(path) -> dict:
    return json.loads("\n".join(line for line in path.read_text().splitlines() if not line.startswith("//")))


def test_a_tls_router_refuses_sessions_without_the_right_credentials(tmp_path, monkeypatch):
    folder = secure_folder(tmp_path, REPO / "deploy" / "secure.toml", monkeypatch)
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    router = open_router([endpoint], str(folder / "router-local.json5"))
    sessions = []
    try:
        sim, planner = session(folder / "sim.json5", endpoint), session(folder / "planner.json5", endpoint)
        sessions += [sim, planner]
        assert sim is not None and planner is not None
        at_sim = Witness(sim, KEYS.robot_cmd_vel)
        assert session(None, endpoint.replace("tls/", "tcp/")) is None, "plain TCP to the TLS port"
        ca_only = tmp_path / "ca-only.json5"  # trusts the CA, has no certificate nor password
        ca_only.write_text(json.dumps({"transport": {"link": {"tls": {"root_ca_certificate": str(folder / "ca.pem")}}}}))
        assert session(ca_only, endpoint) is None
        no_password = _profile(folder / "planner.json5")  # the planner's key without its password
        del no_password["transport"]["auth"]
        (tmp_path / "no-password.json5").write_text(json.dumps(no_password))
        for name in ("ca.pem", "planner.pem", "planner.key"):
            (tmp_path / name).write_bytes((folder / name).read_bytes())
        assert session(tmp_path / "no-password.json5", endpoint) is None
        # The observer's certificate with the planner's password: a session, but nobody the policy knows.
        mixed = _profile(folder / "observer.json5")
        mixed["transport"]["auth"] = _profile(folder / "planner.json5")["transport"]["auth"]
        (tmp_path / "mixed.json5").write_text(json.dumps(mixed))
        for name in ("observer.pem", "observer.key"):
            (tmp_path / name).write_bytes((folder / name).read_bytes())
        impostor = session(tmp_path / "mixed.json5", endpoint)
        sessions.append(impostor)
        time.sleep(0.3)
        if impostor is not None:
            try_put(impostor, KEYS.robot_cmd_vel, b"impostor drives", times=5)
        try_put(planner, KEYS.robot_cmd_vel, b"planner drives", times=5)
        assert at_sim.payloads() and set(at_sim.payloads()) == {b"planner drives"}
    finally:
        for s in sessions:
            if s is not None:
                s.close()
        router.close()


def test_an_exported_profile_works_from_any_folder_without_our_loader(tmp_path, monkeypatch):
    """rmw_zenoh takes a plain Zenoh config (ZENOH_SESSION_CONFIG_URI): `srs secure export` makes its paths absolute."""
    folder = secure_folder(tmp_path, REPO / "deploy" / "secure.toml", monkeypatch)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    done = subprocess.run([sys.executable, "-m", "app.cli", "secure", "export", str(folder / "robot.json5")],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    (elsewhere / "ros.json5").write_text(done.stdout)
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    router = open_router([endpoint], str(folder / "router-local.json5"))
    monkeypatch.chdir(elsewhere)
    try:
        conf = zenoh.Config.from_file(str(elsewhere / "ros.json5"))
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        s = zenoh.open(conf)
        s.close()
    finally:
        router.close()
    bad = subprocess.run([sys.executable, "-m", "app.cli", "secure", "export", str(tmp_path / "nope.json5")],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "not found" in bad.stderr
