"""`srs secure init DIR`: a private CA, a key and certificate per identity, passwords and the routers' policy.

    srs secure init ~/srs-secure                                  # one machine: deploy/secure.toml
    SRS_SECURE_DIR=~/srs-secure srs launch deploy/secure.toml
    srs status --set bus.zenoh_config=$HOME/srs-secure/observer.json5

    srs secure init ~/srs-secure --launch deploy/two-hosts.toml \\
        --address robot=192.168.1.10 --address operator=192.168.1.20  # two machines: copy DIR/<host>.files
    srs secure export ~/srs-secure/robot.json5 > ~/ros-zenoh.json5       # for ZENOH_SESSION_CONFIG_URI

What it writes (keys and passwords readable by the owner only):

- ``ca.pem`` (every host needs it) and ``ca.key`` (needed by nobody at run time: keep it offline);
- per identity — every service (sim, tracker, explorer, planner, hmi, participant, bridge, map) and the
  roles robot, operator, observer and launcher (`deploy.secure_policy.ROLES`) — ``<id>.pem``/``.key``
  (common name = the identity) and ``<id>.json5``, the session config any `srs` command takes with
  ``--set bus.zenoh_config=DIR/<id>.json5``: client mode to its host's router over TLS with its
  certificate, its user and password;
- per host of the launch file: ``router-<host>.pem``/``.key``/``.json5`` (TLS only, mutual
  authentication, the user/password dictionary ``users-<host>.txt`` of the identities placed there,
  and the access-control policy of `deploy.secure_policy`), and ``<host>.files``, the files that host needs;
- per host that runs the HMI: ``page-<host>.pem``/``.key``, the web page's HTTPS certificate (server
  authentication, the same names as the host's router: loopback and its ``--address``es), which
  ``[hmi] tls_cert`` / ``tls_key`` take; a browser trusts it once ``ca.pem`` is imported as an authority;
- ``policy.txt``: who may do what, readable.

Placement comes from the launch file: a service runs where the file runs it (its identity is the
name of its ``bus.zenoh_config`` file); the operator, observer and launcher roles may connect to
every host, the robot role to the hosts running the simulator, the bridge or the map server. On a
single host every identity is placed there. Paths inside the json5 files are relative to DIR, so a
host's files work wherever they are copied.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import sys
from pathlib import Path

from deploy.secure_policy import IDENTITIES, SERVICES, access_control, describe, identity_rights

REPO_DEPLOY = Path(__file__).resolve().parent
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
# Where a role may connect: every host, or only the hosts running one of these services.
ROBOT_SIDE = ("sim", "bridge", "map")


class SecureError(ValueError):
    """The request cannot be honoured; the text says why and what to do."""


# --- placement from the launch file ---------------------------------------------------------------

def placement(plan) -> dict[str, set[str]]:
    """host -> the identities that may connect to its router (see the module docstring)."""
    hosts: dict[str, set[str]] = {h: set() for h in plan.hosts}
    for service in plan.services:
        config = next((a.split("=", 1)[1] for a in service.argv if a.startswith("bus.zenoh_config=")), None)
        if config is None:
            raise SecureError(f"{plan.path}: service {service.name} has no --set bus.zenoh_config=...: in a secure "
                              "launch file every service needs its own identity")
        identity = Path(config).stem
        if identity not in IDENTITIES:
            raise SecureError(f"{plan.path}: service {service.name} uses {config}, not one of the identities "
                              f"({', '.join(IDENTITIES)})")
        hosts[service.host].add(identity)
    if len(hosts) == 1:
        hosts[next(iter(hosts))] = set(IDENTITIES)
        return hosts
    for host, identities in hosts.items():
        identities.update(("operator", "observer", "launcher"))
        if identities & set(ROBOT_SIDE):
            identities.add("robot")
    return hosts


def _loopback(endpoint: str) -> str:
    proto, _, address = endpoint.partition("/")
    port = address.rsplit(":", 1)[-1]
    return f"{proto}/127.0.0.1:{port}"


# --- the configs ---------------------------------------------------------------------------------

def _json5(comment: str, body: dict) -> str:
    return "".join(f"// {line}\n" for line in comment.splitlines()) + json.dumps(body, indent=2) + "\n"


def client_config(identity: str, password: str, endpoints: list[str]) -> dict:
    return {
        "mode": "client",
        "connect": {"endpoints": endpoints},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"protocols": ["tls"],
                     "tls": {"root_ca_certificate": "ca.pem", "connect_certificate": f"{identity}.pem",
                             "connect_private_key": f"{identity}.key", "enable_mtls": True,
                             "verify_name_on_connect": True}},
            "auth": {"usrpwd": {"user": identity, "password": password}},
        },
    }


def router_config(router: str, password: str, acl: dict, users_file: str) -> dict:
    return {
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"protocols": ["tls"],
                     "tls": {"root_ca_certificate": "ca.pem", "listen_certificate": f"{router}.pem",
                             "listen_private_key": f"{router}.key", "connect_certificate": f"{router}.pem",
                             "connect_private_key": f"{router}.key", "enable_mtls": True,
                             "verify_name_on_connect": True}},
            "auth": {"usrpwd": {"user": router, "password": password, "dictionary_file": users_file}},
        },
        "access_control": acl,
    }


def init(folder: Path, plan, addresses: dict[str, list[str]], keys, ros_domain: int = 0, days: int = 825,
         force: bool = False) -> dict[str, list[str]]:
    """Write everything (see the module docstring); returns host -> the files that host needs."""
    folder = folder.resolve()
    if (folder / "ca.pem").exists() and not force:
        raise SecureError(f"{folder} already holds a CA (ca.pem): give another folder, or --force to replace every key")
    unknown = set(addresses) - set(plan.hosts)
    if unknown:
        raise SecureError(f"--address for {', '.join(sorted(unknown))}: not a host of {plan.path} ({', '.join(plan.hosts)})")
    from deploy.pki import make_ca, make_leaf, write_file, write_pair  # cryptography: only when keys are made

    folder.mkdir(parents=True, exist_ok=True)
    folder.chmod(0o700)
    placed = placement(plan)
    rights = identity_rights(keys, ros_domain)
    routers = {host: f"router-{host}" for host in plan.hosts}
    passwords = {name: secrets.token_urlsafe(24) for name in (*IDENTITIES, *routers.values())}

    ca_key, ca_cert = make_ca(days=max(days, 3650))
    write_pair(folder, "ca", ca_key, ca_cert)
    for identity in IDENTITIES:
        write_pair(folder, identity, *make_leaf(identity, ca_key, ca_cert, days))
        hosts = [h for h in plan.hosts if identity in placed[h]] or list(plan.hosts)
        endpoints = sorted({_loopback(e) for h in hosts for e in plan.hosts[h].listen})
        comment = (f"srs secure init: the session of {identity!r} (client of its host's router, TLS, user/password).\n"
                   f"Use it with: --set bus.zenoh_config={folder / (identity + '.json5')}")
        profile = client_config(identity, passwords[identity], endpoints)
        write_file(folder / f"{identity}.json5", _json5(comment, profile), private=True)
    files: dict[str, list[str]] = {}
    for host, router in routers.items():
        names = [*LOOPBACK_NAMES, *addresses.get(host, [])]
        write_pair(folder, router, *make_leaf(router, ca_key, ca_cert, days, server_names=names))
        local = sorted(placed[host])
        peers = {routers[other]: sorted(placed[other]) for other in plan.hosts if other != host}
        acl = access_control(rights, local, peers)
        users = sorted({*local, *peers})
        write_file(folder / f"users-{host}.txt", "".join(f"{u}:{passwords[u]}\n" for u in users), private=True)
        comment = (f"srs secure init: the router of host {host!r} (TLS only, mutual authentication, user/password, "
                   f"access control).\nIts certificate names: {', '.join(names)}.")
        config = router_config(router, passwords[router], acl, f"users-{host}.txt")
        write_file(folder / f"{router}.json5", _json5(comment, config), private=True)
        files[host] = ["ca.pem", f"{router}.json5", f"{router}.pem", f"{router}.key", f"users-{host}.txt", "policy.txt",
                       *(f"{i}.{ext}" for i in local for ext in ("json5", "pem", "key"))]
        if "hmi" in placed[host]:  # the page is served from here: its HTTPS certificate, under the router's names
            write_pair(folder, f"page-{host}", *make_leaf(f"page-{host}", ca_key, ca_cert, days, server_names=names))
            files[host] += [f"page-{host}.pem", f"page-{host}.key"]
        write_file(folder / f"{host}.files", "".join(f + "\n" for f in files[host]), private=False)
    where = "".join(f"  {h}: {', '.join(sorted(placed[h]))}\n" for h in plan.hosts)
    write_file(folder / "policy.txt", "Who may do what on the bus (derived from common/contract/keys.py's KEY_TABLE)\n\n"
               f"{describe(rights)}\n\nPlaced on each host:\n{where}", private=False)
    return files


# --- the command ---------------------------------------------------------------------------------

def _parse_addresses(values: list[str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for value in values:
        host, sep, address = value.partition("=")
        if not sep or not host or not address:
            raise SecureError(f"--address {value!r}: use HOST=ADDRESS (an IP address or a DNS name the other host uses)")
        out.setdefault(host, []).append(address)
    return out


def absolute_profile(path: Path) -> dict:
    """A json5 file of `srs secure init` with its file paths made absolute, for programs that take them
    from their working folder (rmw_zenoh's ZENOH_SESSION_CONFIG_URI, zenohd)."""
    text = "\n".join(line for line in path.read_text().splitlines() if not line.lstrip().startswith("//"))
    try:
        body = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SecureError(f"{path}: not a file written by srs secure init ({exc})") from None
    tls = body.get("transport", {}).get("link", {}).get("tls", {})
    usrpwd = body.get("transport", {}).get("auth", {}).get("usrpwd", {})
    for settings, names in ((tls, ("root_ca_certificate", "listen_certificate", "listen_private_key",
                                   "connect_certificate", "connect_private_key")), (usrpwd, ("dictionary_file",))):
        for name in names:
            if name in settings and not Path(settings[name]).is_absolute():
                settings[name] = str(path.resolve().parent / settings[name])
    return body


def _cmd_export(args: argparse.Namespace) -> int:
    path = Path(args.file).expanduser()
    try:
        if not path.is_file():
            raise SecureError(f"{path}: not found")
        print(json.dumps(absolute_profile(path), indent=2))
    except SecureError as exc:
        print(f"srs secure export: {exc}", file=sys.stderr)
        return 2
    return 0


def _cmd_init(args: argparse.Namespace) -> int:
    from common.contract.keys import Keys
    from deploy.launch import LaunchError, read_launch_file

    folder = Path(args.dir).expanduser().resolve()
    os.environ.setdefault("SRS_SECURE_DIR", str(folder))  # the launch files name their configs through it
    try:
        plan = read_launch_file(args.launch, check_files=False)
        files = init(folder, plan, _parse_addresses(args.address), Keys(args.namespace, args.robot_id, args.human_id),
                     ros_domain=args.ros_domain, days=args.days, force=args.force)
    except (SecureError, LaunchError, ValueError) as exc:
        print(f"srs secure init: {exc}", file=sys.stderr)
        return 2
    print(f"wrote a private CA and {len(SERVICES)} service and {len(IDENTITIES) - len(SERVICES)} role identities, "
          f"{len(files)} router(s), in {folder} (policy: {folder / 'policy.txt'})")
    if len(files) == 1:
        print(f"run:   SRS_SECURE_DIR={folder} srs launch {args.launch}")
    else:
        for host in files:
            print(f"{host}: copy the files listed in {folder / (host + '.files')}, e.g. "
                  f"rsync -a --files-from={folder / (host + '.files')} {folder}/ {host}:srs-secure/")
    print(f"look:  srs status --set bus.zenoh_config={folder / 'observer.json5'}")
    print(f"keep {folder / 'ca.key'} offline: no host needs it")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("secure", help="keys, certificates and access rules for a secure deployment",
                              description="Create what a secure deployment needs: TLS with mutual authentication, "
                                          "a user and password per service, access control from the key registry.")
    sub = p.add_subparsers(dest="secure_command", metavar="ACTION", required=True)
    q = sub.add_parser("init", help="create a CA, per-identity keys, configs and the routers' policy in DIR",
                       description=__doc__.split("\n\n", 1)[0])
    q.add_argument("dir", help="folder to write (created; refused if it already holds a CA, unless --force)")
    q.add_argument("--launch", default=str(REPO_DEPLOY / "secure.toml"),
                   help="launch file giving the hosts and where each service runs (default: deploy/secure.toml)")
    q.add_argument("--address", action="append", default=[], metavar="HOST=ADDRESS",
                   help="an address another host reaches HOST's router at (its certificate names it); repeatable")
    q.add_argument("--namespace", default="srs")
    q.add_argument("--robot-id", default="r1")
    q.add_argument("--human-id", default="h1")
    q.add_argument("--ros-domain", type=int, default=0, help="ROS_DOMAIN_ID of the robot's ROS 2 nodes (bridge.domain_id)")
    q.add_argument("--days", type=int, default=825, help="validity of the certificates (the CA: at least 10 years)")
    q.add_argument("--force", action="store_true", help="replace the keys of a folder that already holds a CA")
    q.set_defaults(func=_cmd_init)
    q = sub.add_parser("export", help="print a json5 of srs secure init with absolute file paths (for rmw_zenoh, zenohd)",
                       description=absolute_profile.__doc__.replace("\n    ", " "))
    q.add_argument("file", help="e.g. DIR/robot.json5")
    q.set_defaults(func=_cmd_export)
