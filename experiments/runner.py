"""Run an experiment plan (setups × origins × episodes) in coverage mode and record it (DESIGN.md §2.6; docs/experiments.md).

In process (default), episodes (`experiments.episode`) run in parallel processes on sim time;
``live`` runs them one at a time through the real services over Zenoh (`experiments.live`). An
episode whose result file exists is skipped, so an interrupted run resumes; the folder's layout
is `experiments.records`::

    plan = ExperimentPlan.from_config(cfg["experiment"])      # experiments.setups
    run_plan(plan, cfg, Path("results/quick"), jobs=2)
"""

from __future__ import annotations

import concurrent.futures
import logging
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from experiments.episode import run_episode
from experiments.origins import check_origins
from experiments.records import episode_paths, write_episode, write_manifest, write_results_csv
from experiments.setups import EpisodeSpec, ExperimentPlan

log = logging.getLogger("srs.experiment")

HEARTBEAT_S = 2.0  # s between redraws of the progress bar while episodes run
LOG_LINE_PERIOD_S = 60.0  # s between "still running" lines when stderr is not a terminal


def _work(spec: EpisodeSpec, base_config: str | None, base_overrides: list[str], out: str) -> tuple[str, float, float]:
    row, series, extras = run_episode(spec, base_config, base_overrides)
    write_episode(Path(out), spec, row, series, extras)
    return spec.episode_id, row["duration"], row["wall_s"]


class Progress:
    """A plain-text progress bar with an ETA on stderr (one line per update when stderr is not a terminal)."""

    def __init__(self, total: int, stream=None, width: int = 30):
        self.total, self.done, self.width = total, 0, width
        self.stream = stream or sys.stderr
        self.started = time.monotonic()
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.last_line = self.started

    def text(self, note: str = "") -> str:
        elapsed = time.monotonic() - self.started
        filled = int(self.width * self.done / max(self.total, 1))
        eta = elapsed / self.done * (self.total - self.done) if self.done else math.nan
        eta_text = _clock(eta) if math.isfinite(eta) else "--:--"
        return (f"[{'#' * filled}{'-' * (self.width - filled)}] {self.done}/{self.total} episodes  "
                f"elapsed {_clock(elapsed)}  ETA {eta_text}  {note}")

    def heartbeat(self) -> None:
        """Redraw with the elapsed time while nothing finished (a terminal only; logs get a line a minute)."""
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + self.text("running ..."))
        elif now - self.last_line >= LOG_LINE_PERIOD_S:
            self.stream.write(self.text("running ...") + "\n")
            self.last_line = now
        else:
            return
        self.stream.flush()

    def update(self, note: str = "") -> None:
        self.done += 1
        self.last_line = time.monotonic()
        self.stream.write(("\r" if self.tty else "") + self.text(note) + ("" if self.tty else "\n"))
        if self.tty and self.done == self.total:
            self.stream.write("\n")
        self.stream.flush()


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


def run_plan(plan: ExperimentPlan, cfg: dict, out: Path, jobs: int = 0, base_config: str | None = None,
             base_overrides: list[str] | None = None, live: bool = False,
             progress_stream=None) -> dict[str, Any]:
    """Run every episode of the plan not yet in ``out``; returns {"ran", "skipped", "wall_s", "failed"}.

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
    if live:
        from experiments.live import run_live_episodes

        for spec in todo:
            try:
                run_live_episodes([spec], cfg, out, base_config, overrides)
                bar.update(spec.episode_id)
            except Exception as exc:  # noqa: BLE001 - one bad episode is reported, the others still run
                log.error("episode %s failed: %s", spec.episode_id, exc)
                failed.append(spec.episode_id)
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
                        eid, sim_s, wall = future.result()
                        bar.update(f"{eid} ({sim_s:.0f} s sim, x{sim_s / max(wall, 1e-9):.0f})")
                    except Exception as exc:  # noqa: BLE001 - one bad episode is reported, the others still run
                        log.error("episode %s failed: %s", spec.episode_id, exc)
                        failed.append(spec.episode_id)
                        bar.update(f"{spec.episode_id} FAILED")
    wall = time.monotonic() - started
    write_results_csv(out)
    timings = {"ran": len(todo) - len(failed), "skipped": skipped, "failed": failed, "wall_s": wall, "jobs": jobs}
    write_manifest(out, cfg, plan, live, timings, starts)
    return timings
