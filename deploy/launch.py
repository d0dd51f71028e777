"""`srs launch`: host the Zenoh router and supervise the services a launch file lists.

    srs launch deploy/local.toml                  # everything on this machine
    srs launch deploy/two-hosts.toml --host robot # only the robot's part, its router joins the operator's

A launch file is TOML::

    [launch]
    name = "local"
    stall_timeout = 10                 # restart a service whose loop stopped (deploy.params; 0 = off)
    start_timeout = 60                 # ... and one that sent no heartbeat this long after its start
    robots = 2                         # a team (deploy.team): per-robot services once per robot
    people = 2                         # and per-person services once per person (--robots / --people override)
    [hosts.local]                      # one router per host (the rmw_zenoh topology)
    listen = ["tcp/127.0.0.1:7447"]    # where this host's router listens
    connect = []                       # other hosts' routers it joins
    zenoh_config = ""                  # optional json5 for the router (TLS, auth, access control: srs secure init)
    [[services]]
    name = "sim"
    host = "local"
    command = ["sim", "--world", "campus"]   # an `srs` subcommand and its arguments
    # exec = ["python3", "my_driver.py"]      # or any program instead of an srs command
    restart = true                            # restart with backoff when it exits or crashes
    env = { KEY = "value" }

Strings may use ``${VAR}`` or ``${VAR:-default}`` from the environment (e.g. the other host's
address), and relative paths are taken from the launch file's folder.

Each service runs as its own OS process in its own process group, connected to its host's router
(``--set bus.connect=[...]`` is added to srs commands, and ``SRS_BUS_CONNECT`` is set for any
program); its output is prefixed with its name. ``SRS_LAUNCH_ID`` names the launch (random, or
the one in the launcher's environment): a restarted simulator resumes the episode it checkpointed
under the same launch (`services.sim.node`). A service that exits is restarted after a backoff
that doubles up to 10 s and resets once it has run for 30 s. A service whose loop has published no
heartbeat with progress for ``stall_timeout`` (`deploy.supervision`: a hung core, a frozen process)
is killed, with the reason in the log, and restarted the same way; so is an srs service loop that
sent no first heartbeat within ``start_timeout`` of its start (it hangs before its first turn). A
program that is not an srs service loop is only restarted when it exits.
Ctrl-C (or SIGTERM) stops everything within 3 s: SIGTERM to every process group, SIGKILL after
2 s. Children also get SIGKILL if the launcher itself dies (PR_SET_PDEATHSIG), so nothing is orphaned.
"""

from __future__ import annotations

import argparse
import ctypes
import logging
import os
import re
import signal
import subprocess
import sys
import threading
import time
import tomllib
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from common.contract.config import ConfigError, parse_override
from deploy.params import LAUNCH

log = logging.getLogger("srs.launch")

BACKOFF_START_S = 1.0
BACKOFF_MAX_S = 10.0
BACKOFF_RESET_AFTER_S = 30.0  # a service that ran this long is considered healthy again
STOP_GRACE_S = 2.0  # SIGTERM → SIGKILL; with the wait this keeps shutdown under 3 s

_PR_SET_PDEATHSIG = 1


class LaunchError(ValueError):
    """A launch file is wrong; the text names the file, the entry and the problem."""


@dataclass
class HostSpec:
    name: str
    listen: list[str]
    connect: list[str] = field(default_factory=list)
    zenoh_config: str = ""


_ENV_REF = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::-([^}]*))?\}")


def _expand(value: str, where: str) -> str:
    def sub(m: re.Match) -> str:
        if m.group(1) in os.environ:
            return os.environ[m.group(1)]
        if m.group(2) is not None:
            return m.group(2)
        raise LaunchError(f"{where}: environment variable {m.group(1)} is not set and has no default")

    return _ENV_REF.sub(sub, value)


# The srs commands that run a service loop, and so publish heartbeats (`common.runtime.service.run_service`);
# their one-shot subcommands (`sim scan`, `explorer fields`, ...) do not.
LOOP_COMMANDS = frozenset({"sim", "tracker", "explorer", "planner", "hmi", "participant", "bridge", "baseline"})
LOOP_SUBCOMMANDS = frozenset({("map", "serve"), ("bridge", "ros2")})


def srs_argv(*args: str) -> list[str]:
    """The argv of the srs command ``args`` in this interpreter (what a launch file's ``command`` runs)."""
    return [sys.executable, "-m", "app.cli", *args]


def runs_a_loop(args: list[str]) -> bool:
    """Whether the srs command ``args`` (without the program) runs a service loop that sends heartbeats."""
    if len(args) >= 2 and (args[0], args[1]) in LOOP_SUBCOMMANDS:
        return True
    return bool(args) and args[0] in LOOP_COMMANDS and (len(args) == 1 or args[1].startswith("-"))


@dataclass
class ServiceSpec:
    name: str
    host: str
    argv: list[str]  # full argv of the process
    is_srs: bool
    restart: bool = True
    env: dict[str, str] = field(default_factory=dict)

    @property
    def heartbeats(self) -> bool:
        """An srs service loop: it must send a first heartbeat within the launch's start_timeout."""
        prefix = srs_argv()
        return self.is_srs and self.argv[:len(prefix)] == prefix and runs_a_loop(self.argv[len(prefix):])


@dataclass
class LaunchPlan:
    name: str
    hosts: dict[str, HostSpec]
    services: list[ServiceSpec]
    path: Path
    stall_timeout: float = LAUNCH.params["stall_timeout"].default
    start_timeout: float = LAUNCH.params["start_timeout"].default
    robots: int = 1
    people: int = 1

    def services_on(self, host: str | None) -> list[ServiceSpec]:
        return [s for s in self.services if host is None or s.host == host]


def read_launch_file(path: str | Path, check_files: bool = True) -> LaunchPlan:
    """The plan of a launch file; check_files=False skips checking that the routers' configs exist
    (`srs secure init` reads the plan to write them)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise LaunchError(f"launch file {path}: not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise LaunchError(f"launch file {path}: not valid TOML ({exc})") from None
    name = data.get("launch", {}).get("name", path.stem)
    stall, start = LAUNCH.params["stall_timeout"], LAUNCH.params["start_timeout"]
    try:
        stall_timeout = stall.check(data.get("launch", {}).get("stall_timeout", stall.default), f"{path}: launch.stall_timeout")
        start_timeout = start.check(data.get("launch", {}).get("start_timeout", start.default), f"{path}: launch.start_timeout")
        team = {k: LAUNCH.params[k].check(data.get("launch", {}).get(k, 1), f"{path}: launch.{k}") for k in ("robots", "people")}
    except ConfigError as exc:
        raise LaunchError(str(exc)) from None
    hosts = {}
    for host_name, h in data.get("hosts", {}).items():
        where = f"{path}: [hosts.{host_name}]"
        if not isinstance(h, dict) or not isinstance(h.get("listen"), list) or not h["listen"]:
            raise LaunchError(f"{where} needs listen = [endpoints]")
        zconf = _expand(str(h.get("zenoh_config", "")), where)
        if zconf and not Path(zconf).is_absolute():
            zconf = str(path.resolve().parent / zconf)
        if check_files and zconf and not Path(zconf).is_file():
            raise LaunchError(f"{where}: zenoh_config {zconf} not found (a secure launch file: create it with "
                              "`srs secure init DIR --launch FILE` and set SRS_SECURE_DIR=DIR)")
        hosts[host_name] = HostSpec(host_name, [_expand(str(e), where) for e in h["listen"]],
                                    [_expand(str(e), where) for e in h.get("connect", [])], zconf)
    if not hosts:
        raise LaunchError(f"{path}: no [hosts.<name>] table")
    services = []
    seen = set()
    for i, s in enumerate(data.get("services", [])):
        where = f"{path}: services[{i}]"
        sname = s.get("name")
        if not isinstance(sname, str) or not sname:
            raise LaunchError(f"{where}: needs a name")
        if sname in seen:
            raise LaunchError(f"{where}: service name {sname!r} used twice")
        seen.add(sname)
        host = s.get("host", next(iter(hosts)))
        if host not in hosts:
            raise LaunchError(f"{where} ({sname}): host {host!r} is not one of {', '.join(hosts)}")
        if ("command" in s) == ("exec" in s):
            raise LaunchError(f"{where} ({sname}): give exactly one of command (an srs subcommand) or exec (a program)")
        args = s.get("command", s.get("exec"))
        if not isinstance(args, list) or not args or not all(isinstance(a, str) for a in args):
            raise LaunchError(f"{where} ({sname}): command/exec must be a non-empty list of strings")
        is_srs = "command" in s
        args = [_expand(a, where) for a in args]
        argv = srs_argv(*args) if is_srs else list(args)
        env = s.get("env", {})
        if not isinstance(env, dict):
            raise LaunchError(f"{where} ({sname}): env must be a table")
        services.append(ServiceSpec(sname, host, argv, is_srs, bool(s.get("restart", True)), {k: str(v) for k, v in env.items()}))
    return LaunchPlan(name, hosts, services, path, stall_timeout, start_timeout, team["robots"], team["people"])


def _die_with_parent() -> None:
    # Runs in the child between fork and exec: new process group (so we can signal the whole
    # group, grandchildren included) and SIGKILL when the launcher dies.
    os.setsid()
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except OSError:
        pass  # not Linux: the process-group kill on shutdown still applies


class Supervised:
    """One service process, restarted with backoff."""

    def __init__(self, spec: ServiceSpec, extra_args: list[str], env: dict[str, str], out: IO[str]):
        self.spec = spec
        self.extra_args = extra_args
        self.env = env
        self.out = out
        self.proc: subprocess.Popen | None = None
        self.started_at = 0.0
        self.backoff = BACKOFF_START_S
        self.next_start = 0.0
        self.starts = 0
        self.stalled = ""  # why the launcher stopped the running process, if it did
        self._reader: threading.Thread | None = None

    def start(self) -> None:
        argv = self.spec.argv + (self.extra_args if self.spec.is_srs else [])
        env = dict(os.environ)
        env.update(self.env)
        env.update(self.spec.env)
        env["PYTHONUNBUFFERED"] = "1"
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     env=env, preexec_fn=_die_with_parent, text=True, bufsize=1)
        self.started_at = time.monotonic()
        self.starts += 1
        log.info("started %s (pid %d)%s", self.spec.name, self.proc.pid, f", restart #{self.starts - 1}" if self.starts > 1 else "")
        self._reader = threading.Thread(target=self._pump, args=(self.proc,), daemon=True)
        self._reader.start()

    def _pump(self, proc: subprocess.Popen) -> None:
        prefix = f"[{self.spec.name}] "
        for line in proc.stdout:
            self.out.write(prefix + line if line.endswith("\n") else prefix + line + "\n")
            self.out.flush()

    def check_stall(self, now: float, watch, timeout: float, start_timeout: float = 0.0) -> None:
        """Kill the process if its loop made no progress for timeout s, or (a service loop) sent no first heartbeat
        within start_timeout s of its start (poll then restarts it); 0 turns either check off."""
        if not self.alive() or self.stalled:
            return
        idle = watch.stalled_for(self.proc.pid, now)
        if idle is None:
            waited = now - self.started_at
            if self.spec.heartbeats and start_timeout > 0 and waited > start_timeout:
                self.stalled = (f"no heartbeat {waited:.1f} s after it started (start_timeout {start_timeout:g} s): "
                                "it hangs before its loop's first turn")
                log.warning("%s (pid %d) stalled: %s; killing it", self.spec.name, self.proc.pid, self.stalled)
                _kill_group(self.proc.pid)
            return
        if timeout <= 0 or idle <= timeout:
            return
        beat = watch.last(self.proc.pid)
        self.stalled = (f"its loop made no progress for {idle:.1f} s (stall_timeout {timeout:g} s; last heartbeat: "
                        f"{beat.turns} turns, {beat.handled} messages handled, {beat.core_errors} core errors)")
        log.warning("%s (pid %d) stalled: %s; killing it", self.spec.name, self.proc.pid, self.stalled)
        _kill_group(self.proc.pid)

    def poll(self, now: float, watch=None) -> None:
        """Restart the process if it exited (or was killed for stalling) and its backoff has passed."""
        if self.proc is not None and self.proc.poll() is not None:
            code = self.proc.returncode
            ran = now - self.started_at
            _kill_group(self.proc.pid)  # what the dead service left running in its group goes with it
            self.close_output()
            if watch is not None:
                watch.forget(self.proc.pid, until_replaced=bool(self.stalled))
            self.proc = None
            if self.stalled:
                code = f"{code} (stalled: {self.stalled})"
                self.stalled = ""
            if not self.spec.restart:
                log.warning("%s exited with code %s; not restarting (restart = false)", self.spec.name, code)
                return
            if ran >= BACKOFF_RESET_AFTER_S:
                self.backoff = BACKOFF_START_S
            self.next_start = now + self.backoff
            log.warning("%s exited with code %s after %.1f s; restarting in %.0f s", self.spec.name, code, ran, self.backoff)
            self.backoff = min(self.backoff * 2, BACKOFF_MAX_S)
        if self.proc is None and self.spec.restart and self.next_start and now >= self.next_start:
            self.next_start = 0.0
            self.start()

    def signal(self, sig: int) -> None:
        if self.proc is not None and self.proc.poll() is None:
            _signal_group(self.proc.pid, sig)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def close_output(self) -> None:
        """Close the output pipe once its reader has passed on what the process wrote."""
        if self._reader is not None:
            self._reader.join(timeout=2.0)
        if self.proc is not None and self.proc.stdout is not None:
            self.proc.stdout.close()


class Launcher:
    """Hosts a router and supervises services until stop() or a signal."""

    def __init__(self, plan: LaunchPlan, host: str | None = None, overrides: list[str] | None = None,
                 env: dict[str, str] | None = None, out: IO[str] | None = None, router: bool = True,
                 stall_timeout: float | None = None):
        if host is not None and host not in plan.hosts:
            raise LaunchError(f"{plan.path}: host {host!r} is not one of {', '.join(plan.hosts)}")
        if host is None and router and len({h.zenoh_config for h in plan.hosts.values()}) > 1:
            # One router cannot stand in for several that each admit their own host's services.
            raise LaunchError(f"{plan.path}: its hosts' routers have configs of their own: start each part with "
                              f"--host ({', '.join(plan.hosts)})")
        self.plan = plan
        self.host = host if host is not None else (next(iter(plan.hosts)) if len(plan.hosts) == 1 else None)
        self.stop_event = threading.Event()
        self.out = out or sys.stdout
        self._router_session = None
        self._want_router = router
        self.procs: list[Supervised] = []
        self._overrides = list(overrides or [])
        self._env = dict(env or {})
        self.launch_id = os.environ.get("SRS_LAUNCH_ID") or uuid.uuid4().hex[:12]
        self.stall_timeout = plan.stall_timeout if stall_timeout is None else stall_timeout
        self.start_timeout = plan.start_timeout
        self.watch = None  # deploy.supervision.HeartbeatWatch on the router's session, once started
        self._watch_bus = None

    def _router_for(self, host: str) -> HostSpec:
        return self.plan.hosts[host]

    def start(self) -> None:
        hosts = [self.host] if self.host else list(self.plan.hosts)
        if self._want_router:
            from common.transport.bus import open_router

            # One router per host; on a single machine running every host's part, one router
            # listening on all the hosts' endpoints stands in for them.
            listen = sorted({e for h in hosts for e in self.plan.hosts[h].listen})
            connect = sorted({e for h in hosts for e in self.plan.hosts[h].connect} - set(listen))
            zconf = next((self.plan.hosts[h].zenoh_config for h in hosts if self.plan.hosts[h].zenoh_config), "")
            self._router_session = open_router(listen, zconf, connect=connect)
            log.info("router listening on %s%s", ", ".join(listen), f", joining {', '.join(connect)}" if connect else "")
            self._start_watch()
        for spec in self.plan.services:
            if spec.host not in hosts:
                continue
            endpoints = [_client_endpoint(e) for e in self.plan.hosts[spec.host].listen]
            connect_arg = "bus.connect=[" + ", ".join(f'"{e}"' for e in endpoints) + "]"
            extra = ["--set", connect_arg] + [a for o in self._overrides for a in ("--set", o)]
            env = dict(self._env, SRS_BUS_CONNECT=",".join(endpoints), SRS_LAUNCH_ID=self.launch_id)
            sup = Supervised(spec, extra, env, self.out)
            self.procs.append(sup)
            sup.start()

    def _start_watch(self) -> None:
        """Hear the services' heartbeats on the router's own session (no credentials of its own needed)."""
        from common.transport.bus import BUS, Bus, BusConfig, keys_from_section
        from deploy.supervision import HeartbeatWatch

        bus_section = BUS.defaults()  # the namespace the services are given (--set bus.namespace=...)
        try:
            for item in self._overrides:
                section, key, value = parse_override(item)
                if section == "bus":
                    bus_section[key] = value
            keys = keys_from_section(bus_section)
        except (ConfigError, ValueError) as exc:  # the services refuse it too, and say so
            log.warning("no hang supervision: %s", exc)
            return
        self._watch_bus = Bus(BusConfig(), "launch", "router", keys, announce=False, session=self._router_session)
        self.watch = HeartbeatWatch(self._watch_bus, self.launch_id)
        if self.stall_timeout > 0:
            log.info("a service whose loop makes no progress for %g s is restarted", self.stall_timeout)

    def supervise_once(self) -> None:
        """Restart whatever exited, or stalled, and is due (call this regularly when driving the launcher)."""
        now = time.monotonic()
        for p in self.procs:
            if self.watch is not None:
                p.check_stall(now, self.watch, self.stall_timeout, self.start_timeout)
            p.poll(now, self.watch)

    def run(self, until: float | None = None) -> None:
        """Supervise until stop() (or the deadline); then stop everything."""
        try:
            while not self.stop_event.is_set():
                self.supervise_once()
                if until is not None and time.monotonic() >= until:
                    break
                self.stop_event.wait(0.1)
        finally:
            self.shutdown()

    def stop(self) -> None:
        self.stop_event.set()

    def shutdown(self) -> None:
        for p in self.procs:
            p.spec.restart = False
            p.signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        while time.monotonic() < deadline and any(p.alive() for p in self.procs):
            time.sleep(0.05)
        for p in self.procs:
            if p.alive():
                log.warning("%s did not stop within %.0f s: killing it", p.spec.name, STOP_GRACE_S)
            # The group may hold grandchildren (e.g. a viewer) even when the leader exited.
            if p.proc is not None:
                _kill_group(p.proc.pid)
                p.proc.wait()
                p.close_output()
        if self._watch_bus is not None:
            self._watch_bus.close()
            self._watch_bus = None
        if self._router_session is not None:
            self._router_session.close()
            self._router_session = None


def _signal_group(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except ProcessLookupError:
        pass  # the whole group is already gone


def _kill_group(pgid: int) -> None:
    _signal_group(pgid, signal.SIGKILL)


def _client_endpoint(listen: str) -> str:
    """Where a local service connects for a router listening on `listen` (0.0.0.0 → loopback)."""
    return listen.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]")


def viewer_env(mode: str, arg: str, port: int, log_dir: Path | None = None):
    """Host the run's Rerun server for a viewer mode (common.viz.server.viewer_setup).

    Returns (environment for the services, finalize) — the services log into one recording
    through SRS_RERUN_URL and SRS_RECORDING_ID; finalize() stops the server after them and returns
    the saved recording's path, if any.
    """
    from common.viz.logger import new_recording_id
    from common.viz.server import viewer_setup

    recording_id = new_recording_id()
    _server, url, finalize = viewer_setup(mode, arg or None, port, log_dir=log_dir, recording_id=recording_id)
    env = {"SRS_RECORDING_ID": recording_id}
    if url:
        env["SRS_RERUN_URL"] = url
    return env, finalize


def add_viewer_options(parser: argparse.ArgumentParser, headless: str) -> None:
    """--viewer, --viewer-arg, --rerun-port; `auto` means spawn with a display, `headless` without."""
    parser.add_argument("--viewer", default="auto", choices=["auto", "spawn", "connect", "web", "save", "none"],
                        help=f"Rerun viewer: auto (default: spawn with a display, else {headless}), spawn (native "
                             "viewer), connect (send to --viewer-arg URL), web (serve the web viewer), save "
                             "(--viewer-arg FILE.rrd), none")
    parser.add_argument("--viewer-arg", default="", help="URL for connect, FILE.rrd for save")
    parser.add_argument("--rerun-port", type=int, default=0, help="port of the run's Rerun server (default: a free one)")


def _cmd_launch(args: argparse.Namespace) -> int:
    from app.options import setup_logging
    from common.transport.net import free_tcp_port
    from common.viz import VizError
    from common.viz.server import has_display

    setup_logging(args.log_level, "launch")
    # A launch runs until stopped: without a display nothing is recorded unless asked (save FILE).
    viewer = ("spawn" if has_display() else "none") if args.viewer == "auto" else args.viewer
    try:
        from deploy.team import expand_team

        plan = read_launch_file(args.file)
        plan = expand_team(plan, args.robots or plan.robots, args.people or plan.people)
        env, finalize = viewer_env(viewer, args.viewer_arg, args.rerun_port or free_tcp_port())
        launcher = Launcher(plan, host=args.host, overrides=args.overrides, env=env, stall_timeout=args.stall_timeout)
    except (LaunchError, VizError) as exc:
        print(f"srs launch: {exc}", file=sys.stderr)
        return 2
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: launcher.stop())
    launcher.start()
    names = ", ".join(p.spec.name for p in launcher.procs) or "no services"
    log.info("launched %s (%s); Ctrl-C stops everything", plan.name, names)
    try:
        launcher.run(until=time.monotonic() + args.duration if args.duration else None)
    finally:
        recording = finalize()
    log.info("stopped%s", f"; recording: {recording}" if recording else "")
    return 0


def _stall_timeout(text: str) -> float:
    try:
        return LAUNCH.params["stall_timeout"].check(float(text), "--stall-timeout")
    except (ValueError, ConfigError) as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _team_size(name: str):
    def parse(text: str) -> int:
        try:
            return LAUNCH.params[name].check(int(text), f"--{name}")
        except (ValueError, ConfigError) as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return parse


def register(subparsers) -> None:
    p = subparsers.add_parser("launch", help="host the router and start the services of a launch file",
                              description="Host a Zenoh router and start, supervise and restart the services a launch "
                                          "file lists, each as its own process. Ctrl-C stops everything.")
    p.add_argument("file", nargs="?", default=str(Path(__file__).resolve().parent / "local.toml"),
                   help="launch file (default: deploy/local.toml)")
    p.add_argument("--host", help="start only the services assigned to this host (multi-machine launch files)")
    p.add_argument("--stall-timeout", type=_stall_timeout, default=None, metavar="S",
                   help="restart a service whose loop made no progress for S seconds (0: off; default: the launch "
                        f"file's [launch] stall_timeout, else {LAUNCH.params['stall_timeout'].default:g})")
    p.add_argument("--robots", type=_team_size("robots"), default=0, metavar="N", help="robots of the team (default: the launch file's "
                   "[launch] robots, else 1): tracker, explorer and planner run once per robot r1..rN")
    p.add_argument("--people", type=_team_size("people"), default=0, metavar="N", help="people of the team (default: [launch] people, "
                   "else 1): participant and hmi run once per person h1..hN")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: run until Ctrl-C)")
    add_viewer_options(p, "none")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="config override passed to every srs service")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    p.set_defaults(func=_cmd_launch)
