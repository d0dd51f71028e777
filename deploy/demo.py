"""`srs demo`: the whole system, working as one, from a single command.

    srs demo                                   # campus world, origin A, virtual participant at level 3
    srs demo --origin C --seed 4 --speed 2     # another start, another object, twice real time
    srs demo --world plaza --viewer save out/demo.rrd

It launches every service as its own process over Zenoh (the launcher hosts the router and one
Rerun server), resets an episode in task mode through the simulator's control queryable, waits
until the object is found (or the timeout), prints the result — who found it and when, the
progress and each agent's contribution, E[T] from the observed progress curve — and where the
recording is, then stops everything and exits 0.

Services that crash are restarted by the launcher, the simulator resuming the episode from its
checkpoint. The demo ends with a clear message and exit code 1 when the episode cannot finish:
the simulator ended it as aborted or came back without it, or the demo's overall deadline
(``--deadline``; by default the start-up time plus twice the episode's timeout at the chosen
speed) passed.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import threading
import time
from pathlib import Path

log = logging.getLogger("srs.demo")

REPO = Path(__file__).resolve().parents[1]
DEMO_SERVICES = ("sim", "tracker", "explorer", "planner", "participant")
RESET_TIMEOUT = 10.0  # s to wait for the simulator's answer to the reset


def demo_plan(args: argparse.Namespace, endpoint: str):
    """The demo's launch plan: one host, every service its own process."""
    from deploy.launch import HostSpec, LaunchPlan, ServiceSpec, srs_argv as srs

    # srs commands: the launcher appends the router endpoint and the overrides.
    services = [
        ServiceSpec("sim", "local", srs("sim", "--no-autostart"), True),
        ServiceSpec("tracker", "local", srs("tracker"), True),
        ServiceSpec("explorer", "local", srs("explorer"), True),
        ServiceSpec("planner", "local", srs("planner"), True),
        ServiceSpec("participant", "local", srs("participant", "--level", str(args.level), "--seed", str(args.seed)), True),
    ]
    if args.hmi_port:
        services.append(ServiceSpec("hmi", "local", srs("hmi", "--set", f"hmi.port={args.hmi_port}",
                                                        "--set", f"hmi.level={args.level}"), True))
    return LaunchPlan("demo", {"local": HostSpec("local", [endpoint])}, services, REPO / "deploy" / "demo.py")


def expected_time(times: list[float], progress: list[float]) -> float:
    """E[T] = ∫ (1 - p) dt / (1 - p0) over the observed curve (trapezoids)."""
    if len(times) < 2 or progress[0] >= 1.0:
        return 0.0
    t, p = times, progress
    area = sum((t[i + 1] - t[i]) * (2 - p[i] - p[i + 1]) / 2 for i in range(len(t) - 1))
    return area / (1 - p[0])


def demo_deadline(args: argparse.Namespace) -> float:
    """Wall seconds the whole demo may take: start-up, then twice the episode at its speed (lockstep as real time)."""
    return args.startup_timeout + 2.0 * args.timeout / (args.speed if args.speed > 0 else 1.0) + 30.0


def run_demo(args: argparse.Namespace) -> int:
    from common.contract.episodes import episode_lost
    from common.contract.keys import Keys
    from common.contract.messages import ControlReply, ControlRequest, EpisodeState, Truth
    from common.transport.bus import Bus, BusConfig
    from common.transport.net import free_tcp_port as free_port
    from common.viz.server import default_viewer_mode
    from deploy.launch import Launcher, viewer_env

    port = args.port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    out_dir = Path(args.out or REPO / "out" / time.strftime("demo-%Y%m%d-%H%M%S"))
    out_dir.mkdir(parents=True, exist_ok=True)

    # The demo ends by itself, so without a display its recording is saved beside the result.
    viewer_mode = args.viewer
    if viewer_mode == "auto":
        viewer_mode = default_viewer_mode()
    viewer_arg = args.viewer_arg or (str(out_dir / "demo.rrd") if viewer_mode == "save" else "")
    env, finalize = viewer_env(viewer_mode, viewer_arg, args.rerun_port or free_port(), log_dir=out_dir)

    overrides = [f"sim.world={args.world}", f"sim.speed={args.speed}", *args.overrides]
    launcher = Launcher(demo_plan(args, endpoint), overrides=overrides, env=env)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())

    keys = Keys()
    overall = args.deadline or demo_deadline(args)
    give_up_at = time.monotonic() + overall
    launcher.start()
    bus = Bus(BusConfig(connect=[endpoint]), "demo", "cli", keys)
    curve_t: list[float] = []
    curve_p: list[float] = []
    latest: dict[str, object] = {}
    result: dict[str, object] = {}
    try:
        log.info("waiting for %s ...", ", ".join(DEMO_SERVICES))
        deadline = time.monotonic() + args.startup_timeout
        prefix = keys.alive_all[:-2]
        while not stop.is_set():
            launcher.supervise_once()
            alive = {k[len(prefix):].split("/", 1)[0] for k in bus.alive(timeout=0.5)}
            missing = sorted(set(DEMO_SERVICES) - alive)
            if not missing:
                break
            if time.monotonic() > deadline:
                log.error("services not up after %.0f s: %s", args.startup_timeout, ", ".join(missing))
                return 1
            time.sleep(0.5)

        def on_truth(key: str, msg: Truth) -> None:
            latest["truth"] = msg

        def on_state(key: str, msg: EpisodeState) -> None:
            latest["state"] = msg

        bus.subscribe_decoded(keys.sim_truth, Truth, on_truth)
        bus.subscribe_decoded(keys.episode_state, EpisodeState, on_state)
        # Liveliness comes up before the queryables: ask for the status until the simulator answers, then
        # reset once (a reset asked again after a slow answer would start a second episode).
        replies: list[ControlReply] = []
        while not replies and time.monotonic() < deadline and not stop.is_set():
            replies = bus.get(keys.sim_control, ControlReply, request=ControlRequest(op="status"), timeout=2.0)
        if replies:
            request = ControlRequest(op="reset", origin=args.origin, seed=args.seed, setup=f"collab_l{args.level}",
                                     mode="task", timeout=args.timeout)
            replies = bus.get(keys.sim_control, ControlReply, request=request, timeout=RESET_TIMEOUT)
        if not replies or not replies[0].ok:
            log.error("the simulator refused the episode: %s", replies[0].message if replies else "no answer")
            return 1
        episode = replies[0].state.episode_id if replies[0].state else ""
        log.info("episode %s: world %s, origin %s, level %d, seed %d", episode, args.world, args.origin, args.level, args.seed)
        last_report = 0.0
        state = None
        seen = False
        while not stop.is_set():
            launcher.supervise_once()
            truth, state = latest.get("truth"), latest.get("state")
            seen = seen or (isinstance(state, EpisodeState) and state.episode_id == episode)
            lost = episode_lost(state, episode) if seen else ""
            if lost:
                log.error("episode %s cannot finish: %s", episode, lost)
                return 1
            if time.monotonic() > give_up_at:
                where = f" (at t = {state.elapsed:.0f} s of it)" if isinstance(state, EpisodeState) and seen else ""
                log.error("episode %s did not finish within the demo's deadline of %.0f s%s", episode, overall, where)
                return 1
            if isinstance(state, EpisodeState) and state.episode_id == episode:
                if isinstance(truth, Truth) and (not curve_t or state.elapsed > curve_t[-1]):
                    curve_t.append(state.elapsed)
                    curve_p.append(truth.progress)
                if state.elapsed - last_report >= 10.0:
                    last_report = state.elapsed
                    log.info("t = %5.0f s  explored %4.1f %%", state.elapsed, 100 * state.progress)
                if state.phase == "finished":
                    break
            time.sleep(0.1)
        if isinstance(state, EpisodeState) and state.phase == "finished" and isinstance(latest.get("truth"), Truth):
            truth = latest["truth"]
            result = {
                "episode": episode, "world": args.world, "origin": args.origin, "level": args.level, "seed": args.seed,
                "found": state.found, "found_by": state.found_by or None,
                "found_time_s": round(state.found_time, 2) if math.isfinite(state.found_time) else None,
                "progress": round(truth.progress, 4), "robot_fraction": round(truth.robot_fraction, 4),
                "human_fraction": round(truth.human_fraction, 4),
                "expected_time_s": round(expected_time(curve_t, curve_p), 2),
                "collisions": truth.collisions,
                "min_robot_person_distance_m": round(truth.min_robot_person_distance, 3)
                if math.isfinite(truth.min_robot_person_distance) else None,
                "processes": {p.spec.name: p.proc.pid for p in launcher.procs if p.proc is not None},
            }
    finally:
        bus.close()
        launcher.shutdown()
        recording = finalize()
    if not result:
        log.error("the demo was stopped before the episode finished")
        return 1
    result["recording"] = str(recording) if recording else None
    (out_dir / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    print()
    if result["found"]:
        print(f"Object found by the {result['found_by']} after {result['found_time_s']:.1f} s.")
    else:
        print(f"Object not found within {args.timeout:.0f} s.")
    print(f"Explored {100 * result['progress']:.1f} % of the area: robot {100 * result['robot_fraction']:.1f} %, "
          f"person {100 * result['human_fraction']:.1f} % (they overlap).")
    print(f"E[T] from the observed progress curve: {result['expected_time_s']:.1f} s; collisions: {result['collisions']}.")
    print(f"Result: {out_dir / 'result.json'}")
    if recording:
        print(f"Recording: {recording}  (open it with: .venv/bin/rerun {recording})")
    return 0


def register(subparsers) -> None:
    from deploy.launch import add_viewer_options

    p = subparsers.add_parser("demo", help="run the whole system until the object is found",
                              description="Launch every service as its own process, run one collaborative search "
                                          "episode with the virtual participant, print the result and exit.")
    p.add_argument("--world", default="campus", help="built-in world or map file (default campus)")
    p.add_argument("--origin", default="A", help="start origin A, B or C (default A)")
    p.add_argument("--level", type=int, default=3, choices=[1, 2, 3], help="communication level of the participant")
    p.add_argument("--seed", type=int, default=1, help="episode seed (object placement, participant)")
    p.add_argument("--speed", type=float, default=1.0, help="sim speed factor (1 = real time)")
    p.add_argument("--timeout", type=float, default=1800.0,
                   help="episode timeout in sim seconds (default 1800: the campus takes two agents 10-20 min to clear)")
    add_viewer_options(p, "save")
    p.add_argument("--hmi-port", type=int, default=0,
                   help="also serve the person's page on this port, to watch: open the address its [hmi] line prints, "
                        "with the page's token (default 0: no page; the participant drives)")
    p.add_argument("--out", help="folder for result.json and the recording (default out/demo-<time>)")
    p.add_argument("--port", type=int, default=0, help="router port (default: a free one)")
    p.add_argument("--startup-timeout", type=float, default=120.0, help="seconds to wait for every service")
    p.add_argument("--deadline", type=float, default=0.0,
                   help="wall seconds the whole demo may take before it gives up with exit code 1 (default 0: the "
                        "start-up timeout plus twice the episode timeout at --speed, plus 30 s)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="config override passed to every service")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])

    def main(args: argparse.Namespace) -> int:
        from app.options import setup_logging

        setup_logging(args.log_level, "demo")
        return run_demo(args)

    p.set_defaults(func=main)
