"""Run an experiment plan (setups × origins × episodes) in coverage mode and record it (DESIGN.md §2.6; docs/experiments.md).

In process (default), episodes (`experiments.episode`) run in parallel processes on sim time;
``live`` runs them one at a time through the real services over Zenoh (`experiments.live`);
``cluster`` sends them to the workers of a Dask scheduler (`experiments.cluster`). An episode
whose result file exists is skipped, so an interrupted run resumes; the folder's layout is
`experiments.records`, the same whichever engine ran it. Progress (tqdm) goes to stderr: a bar
on a terminal, a status line a minute in a log::

    plan = ExperimentPlan.from_config(cfg["experiment"])      # experiments.setups
    run_plan(plan, cfg, Path("results/quick"), jobs=2)
    run_plan(plan, cfg, Path("results/quick"), cluster="tcp://scheduler:8786")
"""

from __future__ import annotations

import concurrent.futures
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from experiments.episode import run_episode
from experiments.origins import check_origins
from experiments.records import episode_paths, write_episode, write_manifest, write_results_csv
from experiments.setups import EpisodeSpec, ExperimentPlan, episode_config

log = logging.getLogger("srs.experiment")

HEARTBEAT_S = 2.0  # s between redraws of the progress bar while episodes run
LOG_LINE_PERIOD_S = 60.0  # s between status lines when stderr is not a terminal (a log file)
LOG_LINE_WIDTH = 160  # characters of a status line in a log (the last episode's note included)


def _work(spec: EpisodeSpec, base_config: str | None, base_overrides: list[str], out: str) -> tuple[str, float, float]:
    row, series, extras = run_episode(spec, base_config, base_overrides)
    write_episode(Path(out), spec, row, series, extras)
    return spec.episode_id, row["duration"], row["wall_s"]


class _Bar(tqdm):
    monitor_interval = 0  # no monitor thread: the runner's loop redraws the bar itself (heartbeat)


class _LogLines:
    """tqdm's output for a stream that is not a terminal: each redraw a line of its own, no carriage returns."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, text: str) -> int:
        line = text.replace("\r", "").strip()
        if line:
            self.stream.write(line + "\n")
        return len(text)

    def flush(self) -> None:
        self.stream.flush()


class Progress:
    """done/total, elapsed, ETA and the last episode on stderr (tqdm): a live bar on a terminal, a line a minute in a log."""

    def __init__(self, total: int, stream=None):
        stream = stream or sys.stderr
        tty = hasattr(stream, "isatty") and stream.isatty()
        # smoothing=0: the ETA from the mean episode time so far (episodes finish in bursts on several jobs).
        self.bar = _Bar(total=total, file=stream if tty else _LogLines(stream), unit="episode", smoothing=0,
                        mininterval=0.5 if tty else LOG_LINE_PERIOD_S, miniters=0, dynamic_ncols=tty,
                        ncols=None if tty else LOG_LINE_WIDTH, ascii=not tty,
                        bar_format="[{bar:30}] {n_fmt}/{total_fmt} episodes  elapsed {elapsed}  ETA {remaining}{postfix}")

    def heartbeat(self) -> None:
        """Redraw with the elapsed time while nothing finishes (at most once a minute in a log)."""
        self.bar.update(0)

    def update(self, note: str = "") -> None:
        """One more episode done; ``note`` says which (and how fast)."""
        self.bar.set_postfix_str(note, refresh=False)
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def run_plan(plan: ExperimentPlan, cfg: dict, out: Path, jobs: int = 0, base_config: str | None = None,
             base_overrides: list[str] | None = None, live: bool = False,
             progress_stream=None, cluster: str = "") -> dict[str, Any]:
    """Run every episode of the plan not yet in ``out``; returns {"ran", "skipped", "wall_s", "failed", "jobs"}.

    In local processes (``jobs``), through the real services (``live``), or on the workers of a Dask
    scheduler (``cluster``, its address: `experiments.cluster`); the folder is the same either way.
    Every origin is checked first (`experiments.origins`): a bad one is a ValueError before anything runs.
    """
    starts = check_origins(cfg, plan)
    out.mkdir(parents=True, exist_ok=True)
    write_manifest(out, cfg, plan, live, {}, starts)
    # Seed-major order: an interrupted or partial run has every setup × origin at least once first.
    todo = sorted((s for s in plan.episodes if not episode_paths(out, s)[1].exists()),
                  key=lambda s: (s.seed, plan.origins.index(s.origin), plan.setups.index(s.setup)))
    skipped = len(plan.episodes) - len(todo)
    if skipped:
        log.info("%d of %d episodes already done in %s: skipped", skipped, len(plan.episodes), out)
    jobs = jobs or os.cpu_count() or 1
    bar = Progress(len(todo), progress_stream)
    started = time.monotonic()
    failed: list[str] = []
    overrides = list(base_overrides or [])
    timings: dict[str, Any] = {}

    def fail(spec: EpisodeSpec, why: Any) -> None:
        log.error("episode %s failed: %s", spec.episode_id, why)
        failed.append(spec.episode_id)
        bar.update(f"{spec.episode_id} FAILED")

    try:
        if live:
            from experiments.live import run_live_episodes

            for spec in todo:
                try:
                    run_live_episodes([spec], cfg, out, base_config, overrides)
                    bar.update(spec.episode_id)
                except Exception as exc:  # noqa: BLE001 - one bad episode is reported, the others still run
                    fail(spec, exc)
        elif cluster and todo:
            from experiments.cluster import run_on_cluster

            def record(spec: EpisodeSpec, row: dict, series: dict, extras: dict) -> None:
                write_episode(out, spec, row, series, extras)
                bar.update(_note(spec.episode_id, row["duration"], row["wall_s"]))

            timings["cluster"] = run_on_cluster(cluster, todo, lambda spec: episode_config(base_config, overrides, spec),
                                                record, fail, bar.heartbeat)
        elif todo:
            with concurrent.futures.ProcessPoolExecutor(max_workers=min(jobs, len(todo))) as pool:
                futures = {pool.submit(_work, spec, base_config, overrides, str(out)): spec for spec in todo}
                pending = set(futures)
                while pending:
                    done, pending = concurrent.futures.wait(pending, timeout=HEARTBEAT_S,
                                                            return_when=concurrent.futures.FIRST_COMPLETED)
                    if not done:
                        bar.heartbeat()
                    for future in done:
                        spec = futures[future]
                        try:
                            bar.update(_note(*future.result()))
                        except Exception as exc:  # noqa: BLE001 - one bad episode is reported, the others still run
                            fail(spec, exc)
    finally:
        bar.close()
    wall = time.monotonic() - started
    write_results_csv(out)
    timings = {"ran": len(todo) - len(failed), "skipped": skipped, "failed": failed, "wall_s": wall, "jobs": jobs,
               **timings}
    write_manifest(out, cfg, plan, live, timings, starts)
    return timings


def _note(episode_id: str, sim_s: float, wall_s: float) -> str:
    return f"{episode_id} ({sim_s:.0f} s sim, x{sim_s / max(wall_s, 1e-9):.0f})"
