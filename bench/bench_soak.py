"""Benchmark: a long simulated run of the whole system, launched; memory of every process and message rates over time.

    .venv/bin/python -m bench.bench_soak                          # 2 simulated hours at speed 8 (~15 min wall)
    .venv/bin/python -m bench.bench_soak --sim-minutes 2 --speed 8 --warmup-minutes 0.5    # a smoke run

`srs launch` of a launch file written in a temporary folder: the simulator (plaza, coverage mode,
``--walkers`` passers-by), tracker, explorer, planner, the page (no tab open) and the virtual
participant at level 3 (it walks and gives instructions), over Zenoh on loopback, the simulator at
``--speed`` times real time. Each episode that ends is followed by the next at once (a reset with the
next seed and origin, as `srs experiments live` does), until ``--sim-minutes`` of simulated time have
run or ``--max-wall-minutes`` have passed (then the JSON says how far it got).

Every ``--sample-s`` of wall time it samples the resident memory (RSS, psutil) of each service's
process and of the launcher (which hosts the router), and counts the messages of every key it heard
since (the bench subscribes to the whole namespace and decodes only the clock and the episode state).
It prints one JSON object: per process the RSS after warm-up and at the end, its growth in % and its
trend (a least-squares slope, MB per simulated hour); per key its rate in messages per simulated
second in the first and the last quarter after warm-up and the decay in %, its spread over ten
windows and its trend (% of its mean per simulated hour), with the machine's load
average in those quarters (the simulator publishes the latest scan of the physics steps of one turn
of its loop, so on a machine shared with other jobs the scans per simulated second follow the load);
the achieved speed, the episodes, the services' restarts, the machine and the budget (memory growth
≤ 5 %, no rate decaying by more than 5 %).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench.common import machine
from common.contract import codec
from common.contract.keys import Keys
from common.contract.messages import Clock, ControlReply, ControlRequest, EpisodeState
from common.transport.bus import Bus, BusConfig
from common.transport.net import free_tcp_port

REPO = Path(__file__).resolve().parents[1]
KEYS = Keys()
BUDGET_GROWTH_PCT = 5.0
BUDGET_DECAY_PCT = 5.0
MIN_RATE = 0.5  # msgs per sim second: keys rarer than this (instructions, statuses) are too sparse to judge a decay
ORIGINS = ("A", "B", "C")
# A consumer's output per input it was given: flat while it keeps up, whatever the simulator's own output rate
# does on a loaded machine (the tracker answers each scan it gets with one PeopleTracks).
RATIOS = {"tracker_people_per_scan": (KEYS.tracker_people, KEYS.robot_scan)}
STARTED = re.compile(r"started (\w+) \(pid (\d+)\)")


def launch_file(folder: Path, port: int, speed: float, walkers: int, timeout: float) -> Path:
    services = {
        "sim": ["sim", "--map", "plaza", "--mode", "coverage", "--setup", "collab_l3", "--timeout", f"{timeout:g}",
                "--speed", f"{speed:g}", "--set", f"sim.walkers={walkers}"],
        "tracker": ["tracker", "--map", "plaza"],
        "explorer": ["explorer", "--map", "plaza", "--set", "explorer.persist=false"],
        "planner": ["planner", "--map", "plaza"],
        "hmi": ["hmi", "--map", "plaza", "--set", "hmi.port=0"],
        "participant": ["participant", "--map", "plaza", "--level", "3", "--seed", "1"],
    }
    lines = ["[launch]", 'name = "soak"', "", "[hosts.local]", f'listen = ["tcp/127.0.0.1:{port}"]', ""]
    for name, command in services.items():
        lines += ["[[services]]", f'name = "{name}"', f"command = {json.dumps(command)}", ""]
    path = folder / "soak.toml"
    path.write_text("\n".join(lines))
    return path


class Heard:
    """What the bench hears on the bus: messages per key, simulated time run, the episodes."""

    def __init__(self):
        self.lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.sim_time = 0.0  # simulated seconds run, summed over episodes (a reset moves the clock back)
        self.last_stamp: float | None = None
        self.first_clock_wall: float | None = None  # time.monotonic() of the first clock: the services are up
        self.episode: EpisodeState | None = None

    def on_sample(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.counts[key] = self.counts.get(key, 0) + 1
        if key == KEYS.sim_clock:
            stamp = codec.decode(payload, Clock).stamp
            with self.lock:
                if self.first_clock_wall is None:
                    self.first_clock_wall = time.monotonic()
                if self.last_stamp is not None and 0.0 < stamp - self.last_stamp < 5.0:
                    self.sim_time += stamp - self.last_stamp
                self.last_stamp = stamp
        elif key == KEYS.episode_state:
            self.episode = codec.decode(payload, EpisodeState)

    def snapshot(self) -> tuple[float, dict[str, int]]:
        with self.lock:
            return self.sim_time, dict(self.counts)


def rss_mb(pid: int) -> float | None:
    try:
        import psutil

        return psutil.Process(pid).memory_info().rss / 2**20
    except ImportError:
        try:
            with open(f"/proc/{pid}/status") as f:
                return next(int(line.split()[1]) / 1024 for line in f if line.startswith("VmRSS:"))
        except (OSError, StopIteration):
            return None
    except Exception:  # the process is gone (a restart in progress)
        return None


def summarise(samples: list[dict], warmup_s: float) -> dict:
    """Memory growth per process and rate decay per key after warm-up (see the module docstring)."""
    after = [s for s in samples if s["sim_s"] >= warmup_s]
    memory: dict = {}
    for proc in sorted({p for s in samples for p in s["rss_mb"]}):
        points = [(s["sim_s"], s["rss_mb"][proc]) for s in after if s["rss_mb"].get(proc) is not None]
        if len(points) < 4:
            continue
        t, mb = np.array(points).T
        k = max(1, len(mb) // 10)  # a tenth of the samples at each end, medians: one GC pause is not a trend
        start, end = float(np.median(mb[:k])), float(np.median(mb[-k:]))
        slope = float(np.polyfit(t / 3600.0, mb, 1)[0]) if np.ptp(t) > 0 else 0.0
        memory[proc] = {"rss_after_warmup_mb": round(start, 1), "rss_end_mb": round(end, 1), "rss_max_mb": round(float(mb.max()), 1),
                        "growth_pct": round(100.0 * (end - start) / start, 2), "slope_mb_per_sim_hour": round(slope, 2)}
    rates: dict = {}
    if len(after) >= 4:
        quarter = len(after) // 4
        first, last = after[: quarter + 1], after[-quarter - 1:]
        for key in sorted(after[-1]["counts"]):
            def rate(window):
                dt = window[-1]["sim_s"] - window[0]["sim_s"]
                n = window[-1]["counts"].get(key, 0) - window[0]["counts"].get(key, 0)
                return n / dt if dt > 0 else 0.0

            r0, r1 = rate(first), rate(last)
            if r0 >= MIN_RATE:
                # Ten windows: the spread and the trend (least squares, % of the mean per simulated hour).
                windows = [after[i: i + len(after) // 10 + 1] for i in range(0, len(after) - 1, max(1, len(after) // 10))]
                mid = np.array([(w[0]["sim_s"] + w[-1]["sim_s"]) / 7200.0 for w in windows if len(w) > 1])
                per = np.array([rate(w) for w in windows if len(w) > 1])
                trend = float(np.polyfit(mid, per, 1)[0] / per.mean() * 100.0) if per.size > 2 and per.mean() > 0 else 0.0
                rates[key] = {"first_quarter_per_sim_s": round(r0, 2), "last_quarter_per_sim_s": round(r1, 2),
                              "decay_pct": round(100.0 * (r0 - r1) / r0, 2), "windows_min_max_per_sim_s":
                              [round(float(per.min()), 2), round(float(per.max()), 2)] if per.size else None,
                              "trend_pct_per_sim_hour": round(trend, 2)}
        # The simulator publishes the latest scan of the steps it takes in one turn of its loop, so the scans per
        # simulated second follow the machine's load (other jobs on its cores), not only the system's own health.
        load = [round(float(np.mean([s.get("load", np.nan) for s in w])), 2) for w in (first, last)]
        return {"memory": memory, "rates": rates, "load_first_last_quarter": load}
    return {"memory": memory, "rates": rates, "load_first_last_quarter": None}


def run(args: argparse.Namespace) -> tuple[dict, list[dict]]:
    folder = Path(tempfile.mkdtemp(prefix="srs-soak-"))
    port = free_tcp_port()
    path = launch_file(folder, port, args.speed, args.walkers, args.episode_timeout)
    env = dict(os.environ, PYTHONUNBUFFERED="1", SRS_STATE_DIR=str(folder / "state"))
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "launch", str(path), "--viewer", "none"], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    pids: dict[str, int] = {"launcher": proc.pid}
    starts: dict[str, int] = {}
    log_tail: list[str] = []

    def read_output() -> None:
        for line in proc.stdout:
            log_tail[:] = (log_tail + [line.rstrip()])[-200:]
            m = STARTED.search(line)
            if m and "srs.launch" in line:
                pids[m.group(1)] = int(m.group(2))
                starts[m.group(1)] = starts.get(m.group(1), 0) + 1

    threading.Thread(target=read_output, daemon=True).start()
    heard = Heard()
    bus = None
    samples: list[dict] = []
    episodes, resets = set(), 0
    wall0 = time.monotonic()
    try:
        deadline = wall0 + 60.0
        while time.monotonic() < deadline and not any("router listening" in line for line in log_tail):
            time.sleep(0.2)
        bus = Bus(BusConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=["tcp/127.0.0.1:0"]), "bench", "soak", KEYS, announce=False)
        bus.subscribe(KEYS.everything, heard.on_sample)
        target_s, wall_limit = args.sim_minutes * 60.0, wall0 + args.max_wall_minutes * 60.0
        next_sample = time.monotonic()
        while heard.snapshot()[0] < target_s and time.monotonic() < wall_limit:
            if proc.poll() is not None:
                raise RuntimeError("the launcher exited:\n" + "\n".join(log_tail[-40:]))
            episode = heard.episode
            if episode is not None:
                episodes.add(episode.episode_id)
                if episode.phase == "finished":
                    resets += 1
                    request = ControlRequest(op="reset", origin=ORIGINS[resets % 3], seed=resets, setup="collab_l3",
                                             mode="coverage", timeout=args.episode_timeout)
                    replies = bus.get(KEYS.sim_control, ControlReply, request, timeout=5.0)
                    if replies and replies[0].ok:
                        heard.episode = replies[0].state
            if time.monotonic() >= next_sample:
                sim_s, counts = heard.snapshot()
                samples.append({"wall_s": time.monotonic() - wall0, "sim_s": sim_s, "counts": counts, "load": os.getloadavg()[0],
                                "rss_mb": {name: rss_mb(pid) for name, pid in dict(pids).items()}})
                next_sample += args.sample_s
            time.sleep(0.1)
    finally:
        if bus is not None:
            bus.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    wall = time.monotonic() - wall0
    running = time.monotonic() - (heard.first_clock_wall or wall0)  # from the first clock on
    sim_s = heard.snapshot()[0]
    # Warm-up: the first minutes fill caches (numba, the observability graph, zenoh's buffers), not leaks.
    warmup_s = min(args.warmup_minutes * 60.0, 0.5 * sim_s)
    result = summarise(samples, warmup_s)
    growth = {p: m["growth_pct"] for p, m in result["memory"].items()}
    decay = {k: r["decay_pct"] for k, r in result["rates"].items()}
    ratios = {name: [round(result["rates"][out][q] / result["rates"][inp][q], 3) for q in ("first_quarter_per_sim_s",
                                                                                         "last_quarter_per_sim_s")]
              for name, (out, inp) in RATIOS.items() if out in result["rates"] and inp in result["rates"]}
    return {
        "name": "soak", "sim_minutes_run": round(sim_s / 60.0, 1), "sim_minutes_asked": args.sim_minutes,
        "wall_minutes": round(wall / 60.0, 1), "speed_asked": args.speed, "speed_achieved": round(sim_s / max(running, 1e-9), 2),
        "startup_wall_s": round((heard.first_clock_wall or wall0) - wall0, 1),
        "finished": sim_s >= args.sim_minutes * 60.0, "warmup_sim_minutes": round(warmup_s / 60.0, 1),
        "episodes": len(episodes), "resets": resets, "walkers": args.walkers, "samples": len(samples),
        "restarts": {name: n - 1 for name, n in starts.items() if n > 1},
        "memory": result["memory"], "rates": result["rates"], "load_first_last_quarter": result["load_first_last_quarter"],
        "ratios_first_last_quarter": ratios,
        "max_growth_pct": max(growth.values(), default=None), "max_decay_pct": max(decay.values(), default=None),
        "budget": {"memory_growth_pct": BUDGET_GROWTH_PCT, "rate_decay_pct": BUDGET_DECAY_PCT},
        "within_budget": bool(growth) and max(growth.values()) <= BUDGET_GROWTH_PCT
        and max(decay.values(), default=0.0) <= BUDGET_DECAY_PCT,
        "machine": machine(),
    }, samples


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sim-minutes", type=float, default=120.0, help="simulated time to run (default 120)")
    p.add_argument("--speed", type=float, default=8.0, help="simulator speed factor (the highest this machine sustains)")
    p.add_argument("--walkers", type=int, default=6, help="passers-by")
    p.add_argument("--episode-timeout", type=float, default=600.0, help="sim seconds an episode may last")
    p.add_argument("--warmup-minutes", type=float, default=10.0, help="simulated minutes before growth is measured")
    p.add_argument("--sample-s", type=float, default=5.0, help="wall seconds between samples")
    p.add_argument("--max-wall-minutes", type=float, default=30.0, help="stop after this long whatever the simulated time")
    p.add_argument("--out", default="", help="also write the JSON (and every sample) to this file")
    args = p.parse_args(argv)
    result, samples = run(args)
    print(json.dumps(result, indent=1))
    if args.out:
        Path(args.out).write_text(json.dumps(dict(result, every_sample=samples), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
