"""`srs experiment` (run a protocol of episodes), `srs report` (tables and plots of a results folder), `srs baseline`.

    srs experiment --world campus --origins A,B,C --episodes 3 --out results/quick --jobs 2
    srs experiment --setups robot_only,frontier,nbv --world plaza --episodes 5 --out results/baselines
    srs experiment --world my_building.yaml --origins 'A=12,3;B=40,22,1.57' --out results/mine
    srs experiment --world campus --out results/quick --cluster tcp://scheduler:8786
    srs experiment --list-setups
    srs report results/quick [--study study/]
    srs baseline --kind frontier                # a baseline as a service (what --live starts)
"""

from __future__ import annotations

import argparse
import json
import sys

from app.options import add_config_options, setup_logging


def _experiment(args: argparse.Namespace) -> int:
    setup_logging(args.log_level, "experiment")
    import logging

    if args.log_level != "DEBUG":
        # The cores' own INFO lines (belief resets, accepted instructions) would drown the progress bar.
        logging.getLogger("srs").setLevel(logging.WARNING)
        logging.getLogger("srs.experiment").setLevel(args.log_level)
    from pathlib import Path

    from experiments.runner import run_plan
    from experiments.setups import SETUPS, ExperimentPlan, experiment_config

    if args.list_setups:
        for name, s in SETUPS.items():
            print(f"{name:24s} {s.description}")
        return 0
    if not args.out:
        print("srs experiment: --out RESULTS_DIR is required", file=sys.stderr)
        return 2
    cli = {"world": args.world, "setups": args.setups, "origins": args.origins, "episodes": args.episodes,
           "seed": args.seed, "timeout": args.timeout, "jobs": args.jobs, "cluster": args.cluster}
    # The options win over --config and --set: they are applied last, strings as TOML strings.
    overrides = list(args.overrides) + [f"experiment.{k}={json.dumps(v)}" for k, v in cli.items() if v is not None]
    try:
        cfg = experiment_config(args.config, overrides)
        plan = ExperimentPlan.from_config(cfg["experiment"])
        exp = cfg["experiment"]
        if exp["cluster"] and args.live:
            raise ValueError("--live runs the services on this machine: it does not combine with --cluster")
        timings = run_plan(plan, cfg, Path(args.out), jobs=exp["jobs"], base_config=args.config,
                           base_overrides=overrides, live=args.live, cluster=exp["cluster"])
    except (ValueError, FileNotFoundError) as exc:
        print(f"srs experiment: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\nsrs experiment: interrupted; finished episodes are kept in {args.out}: "
              "run the same command again to resume", file=sys.stderr)
        return 130
    print(f"{timings['ran']} episodes run, {timings['skipped']} skipped (done), {len(timings['failed'])} failed, "
          f"{timings['wall_s']:.0f} s; results in {args.out}/results.csv (srs report {args.out})")
    return 1 if timings["failed"] else 0


def _report(args: argparse.Namespace) -> int:
    setup_logging(args.log_level, "report")
    from pathlib import Path

    from experiments.report import write_report

    try:
        path = write_report(Path(args.results), Path(args.study) if args.study else None)
    except FileNotFoundError as exc:
        print(f"srs report: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0


def _baseline(args: argparse.Namespace) -> int:
    from app.options import effective_config
    from experiments.baseline_node import run
    from experiments.baselines import BASELINES

    if args.kind not in BASELINES:
        print(f"srs baseline: unknown --kind {args.kind!r}; known: {', '.join(BASELINES)}", file=sys.stderr)
        return 2
    cfg = effective_config(args)
    setup_logging(args.log_level, "baseline")
    return run(cfg, args.kind, args.map)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "experiment", help="run experiment episodes (setups × origins × episodes) in coverage mode",
        description="Run the paper's validation protocol, or any set of setups, in coverage mode: each episode "
                    "runs until the explored fraction reaches sim.coverage_target or the timeout, and records a 10 Hz "
                    "time series and a result row (E[T], times to 50/90 %, contributions, fluency, safety). "
                    "In-process on sim time by default (deterministic, parallel over CPU cores, resumable: finished "
                    "episodes are skipped); --live runs the same episodes through the real services over Zenoh, --cluster on "
                    "the workers of a Dask scheduler. Origins are the map's names or poses (NAME=x,y[,theta]). "
                    "Unset options come from [experiment] (srs config --section experiment).")
    p.add_argument("--world", help="map: built-in world (campus, plaza), map_server .yaml or vector .toml")
    p.add_argument("--setups", help="comma-separated setups (see --list-setups)")
    p.add_argument("--origins", help="where episodes start: the map's origin names (A,B,C) and/or poses "
                                     "NAME=x,y[,theta] separated by ';', e.g. 'A=12,3;B=40,22,1.57'")
    p.add_argument("--episodes", type=int, help="episodes per setup and origin (seeds seed..seed+N-1)")
    p.add_argument("--seed", type=int, help="first seed")
    p.add_argument("--timeout", type=float, help="sim seconds per episode at most")
    p.add_argument("--out", metavar="RESULTS_DIR", help="results folder (created; an existing one is resumed)")
    p.add_argument("--jobs", type=int, help="parallel episodes (default: the number of CPUs)")
    p.add_argument("--cluster", metavar="tcp://HOST:8786",
                   help="run the episodes on the workers of this Dask scheduler (pip install 'srs-search[cluster]')")
    p.add_argument("--live", action="store_true", help="run through the real services over Zenoh (one episode at a time)")
    p.add_argument("--list-setups", action="store_true", help="print the known setups and exit")
    add_config_options(p)
    p.set_defaults(func=_experiment)

    b = subparsers.add_parser(
        "baseline", help="run a robot-only baseline (nearest frontier, next-best-view) in place of the planner",
        description="A comparison explorer of `srs experiment` as a service: it drives the robot towards the nearest "
                    "frontier or the greedy next-best view of the explorer's map, with the planner's limits and safety "
                    "stop ([planner]); what `srs experiment --live` starts for the frontier and nbv setups.")
    b.add_argument("--kind", required=True, help="which baseline: frontier or nbv")
    b.add_argument("--map", help="map to use (default: fetch it from the bus's map queryable)")
    add_config_options(b)
    b.set_defaults(func=_baseline)

    r = subparsers.add_parser(
        "report", help="write report.md and PNG plots for an experiment results folder",
        description="Read RESULTS_DIR (from srs experiment) and write RESULTS_DIR/report.md with tables (mean, std, "
                    "95 % CI per setup × origin), E[T] as a Kaplan-Meier restricted mean, the claims as paired "
                    "comparisons on the same seeds (CIs, Wilcoxon test), and PNG plots: progress curves and concurrent "
                    "activity per origin, "
                    "E[T] bars with the physical limit, fluency bars; with --study, the survey answers per level and "
                    "the instructions participants used.")
    r.add_argument("results", metavar="RESULTS_DIR")
    r.add_argument("--study", metavar="FOLDER", help="a study folder from `srs hmi --study` to report as well")
    add_config_options(r)
    r.set_defaults(func=_report)
