"""`srs experiment --cluster`: a real `dask scheduler` and `dask worker` processes on loopback, no LocalCluster.

The same four plaza episodes (a map_server map given by a relative path the workers cannot see,
origins given as poses) run in process and through the cluster; one worker is killed in the
middle of an episode, which runs again on the other, and the result rows and series come out
identical (the machine fields wall_s, cpu_s and the real-time factors aside). A third worker runs
a copy of the project with one source file changed and is refused. The checks a worker makes on
what a task carries (project, config, map) are exercised directly too.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common.transport.net import free_tcp_port
from common.world.maps import OccupancyGrid, load_map, save_map_server
from experiments import cli
from experiments.cluster import EVENT_TOPIC, ClusterRefusal, EpisodeTask, MapPackage, config_hash, project_identity, run_task
from experiments.records import RUN_ONLY_KEYS, read_results
from experiments.setups import EpisodeSpec, episode_config

distributed = pytest.importorskip("distributed")

REPO = Path(__file__).resolve().parents[1]
DASK = Path(sys.executable).parent / "dask"
WORLD = "plaza_ms.yaml"  # relative: the client's folder has it, the workers' folders do not
ORIGINS = "A=13,16.5;B=21,14,1.5708"
PLAN = ["--world", WORLD, "--setups", "robot_only,collab_l3", "--origins", ORIGINS, "--episodes", "1",
        "--timeout", "60"]
MACHINE_FIELDS = {"wall_s", "cpu_s", "real_time_factor", "real_time_factor_cpu"}
# s after an episode started on a worker that the worker is killed: well inside a 60 s plaza episode, which
# takes ~2 s of CPU at ~30x real time.
KILL_AFTER_S = 0.3


def srs(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="srs")
    cli.register(parser.add_subparsers())
    args = parser.parse_args(list(argv))
    return args.func(args)


def write_plaza_map_server(folder: Path) -> Path:
    """plaza as a map_server map without named origins (what a SLAM map of one's building looks like)."""
    folder.mkdir(parents=True, exist_ok=True)
    plaza = load_map("plaza")
    save_map_server(OccupancyGrid(plaza.free, plaza.resolution, plaza.origin, "plaza_ms"), folder / WORLD)
    return folder / WORLD


def comparable(rows: list[dict]) -> list[dict]:
    return [{k: "nan" if isinstance(v, float) and math.isnan(v) else v for k, v in r.items() if k not in MACHINE_FIELDS}
            for r in rows]


def _start(argv: list, folder: Path, env: dict | None = None) -> subprocess.Popen:
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "log.txt", "wb") as log:  # the child keeps its own copy of the descriptor
        return subprocess.Popen([str(a) for a in argv], cwd=folder, stdout=log, stderr=subprocess.STDOUT,
                                env=env, start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _old_version(tmp_path: Path) -> Path:
    """A copy of the project's packages with one source file changed: another version of srs-search."""
    copy = tmp_path / "old_src"
    for package in ("app", "common", "services", "deploy", "experiments"):
        shutil.copytree(REPO / package, copy / package, ignore=shutil.ignore_patterns("__pycache__"))
    with open(copy / "experiments" / "metrics.py", "a") as f:
        f.write("# an edit the client does not have\n")
    return copy


@pytest.fixture
def cluster(tmp_path):
    """A scheduler, two workers of this project (w1, w2) and one of a changed copy (old), each its own process."""
    address = f"tcp://127.0.0.1:{free_tcp_port()}"
    procs = {"scheduler": _start([DASK, "scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1],
                                  "--no-dashboard"], tmp_path / "scheduler")}
    old_env = {**os.environ, "PYTHONPATH": str(_old_version(tmp_path))}
    for name, env in (("w1", None), ("w2", None), ("old", old_env)):
        procs[name] = _start([DASK, "worker", address, "--name", name, "--nthreads", "1", "--no-nanny",
                              "--no-dashboard", "--host", "127.0.0.1", "--local-directory", tmp_path / name / "dask"],
                             tmp_path / name, env)
    client = None
    try:
        client = distributed.Client(address, timeout=60, set_as_default=False)
        client.wait_for_workers(3, timeout=120)
        yield address, procs, client
    finally:
        if client is not None:
            client.close()
        for proc in reversed(list(procs.values())):
            _stop(proc)


def _kill_a_worker_mid_episode(run: subprocess.Popen, procs: dict, client, out: Path) -> tuple[str, str]:
    """SIGKILL the worker of the first collab_l3 episode KILL_AFTER_S after the episode started; (worker, episode)."""
    deadline = time.monotonic() + 180
    while run.poll() is None and time.monotonic() < deadline:
        started = [event for _, event in client.get_events(EVENT_TOPIC) if "collab_l3" in event["episode"]]
        if started:
            time.sleep(KILL_AFTER_S)
            name, episode = started[0]["name"], started[0]["episode"]
            running = {str(k) for keys in client.processing().values() for k in keys}
            assert any(episode in key for key in running) and not (out / "episodes" / f"{episode}.json").exists()
            os.killpg(procs[name].pid, signal.SIGKILL)
            procs[name].wait()
            return name, episode
        time.sleep(0.05)
    raise AssertionError("no collab_l3 episode started on a worker")


def test_cluster_episodes_match_in_process_ones_a_killed_worker_loses_only_its_episode(cluster, tmp_path, monkeypatch):
    address, procs, client = cluster
    client_dir = tmp_path / "client"
    write_plaza_map_server(client_dir)
    monkeypatch.chdir(client_dir)
    assert srs("experiment", *PLAN, "--out", "local", "--jobs", "2") == 0

    command = [sys.executable, "-m", "app.cli", "experiment", *PLAN, "--out", "remote", "--cluster", address]
    run = subprocess.Popen(command, cwd=client_dir, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed, episode = _kill_a_worker_mid_episode(run, procs, client, client_dir / "remote")
    out, err = run.communicate(timeout=180)
    assert run.returncode == 0, err
    assert "4 episodes run, 0 skipped (done), 0 failed" in out
    assert "(old) refused: it runs another version of srs-search: source" in err
    assert f"({killed}) left the cluster" in err and f"episode {episode} ran 2 times" in err, err

    local, remote = read_results(client_dir / "local"), read_results(client_dir / "remote")
    assert [r["episode"] for r in remote] == [r["episode"] for r in local] and len(local) == 4
    assert comparable(remote) == comparable(local)
    for series in (client_dir / "local" / "episodes").glob("*.csv"):
        assert series.read_bytes() == (client_dir / "remote" / "episodes" / series.name).read_bytes(), series.name
    manifest = json.loads((client_dir / "remote" / "manifest.json").read_text())
    info = manifest["timings"]["cluster"]
    survivor = ({"w1", "w2"} - {killed}).pop()
    assert info["retried"] == {episode: [killed, survivor]} and info["ran_on"][episode] == survivor
    assert set(info["accepted"]) == {"w1", "w2"} and "another version" in info["refused"]["old"]
    assert manifest["starts"] == {"A": [13.0, 16.5, 0.0], "B": [21.0, 14.0, 1.5708]}
    local_manifest = json.loads((client_dir / "local" / "manifest.json").read_text())
    assert manifest["config"]["experiment"]["cluster"] == address

    def results_config(m: dict) -> dict:  # the config without what only selects episodes or how they run
        return {s: {k: v for k, v in sec.items() if (s, k) not in RUN_ONLY_KEYS} for s, sec in m["config"].items()}

    assert results_config(manifest) == results_config(local_manifest)
    assert manifest["episodes"] == local_manifest["episodes"]

    # Resume through the cluster: only the missing episode runs, on the worker that is left.
    (client_dir / "remote" / "episodes" / "robot_only__B__s0.json").unlink()
    again = subprocess.run(command, cwd=client_dir, capture_output=True, text=True, timeout=180)
    assert again.returncode == 0, again.stderr
    assert "1 episodes run, 3 skipped (done), 0 failed" in again.stdout
    assert comparable(read_results(client_dir / "remote")) == comparable(local)


def _task(spec: EpisodeSpec, package: MapPackage, **changes) -> EpisodeTask:
    cfg = episode_config(None, [], spec)
    fields = {"spec": spec, "config": cfg, "config_hash": config_hash(cfg), "map": package,
              "project": project_identity(), "run": "test", **changes}
    return EpisodeTask(**fields)


def test_a_worker_refuses_another_version_an_altered_config_and_a_map_that_differs(tmp_path, monkeypatch):
    monkeypatch.chdir(write_plaza_map_server(tmp_path / "client").parent)
    package = MapPackage.of(WORLD)
    spec = EpisodeSpec(WORLD, "robot_only", "A", 0, 2.0, (13.0, 16.5, 0.0))
    with pytest.raises(ClusterRefusal, match="another version of srs-search: source"):
        run_task(_task(spec, package, project={**project_identity(), "source": "0" * 64}))
    with pytest.raises(ClusterRefusal, match="config of robot_only__A__s0 arrived altered"):
        run_task(_task(spec, package, config_hash="0" * 64))

    # A worker without the file rebuilds the map from the content sent (image named relatively).
    monkeypatch.chdir(tmp_path)
    grid = package.load(cache=tmp_path / "cache")
    assert grid.content_hash == load_map(tmp_path / "client" / WORLD).content_hash
    assert sorted(p.name for p in (tmp_path / "cache").rglob("*") if p.is_file()) == ["plaza_ms.pgm", WORLD]
    row, _, _ = run_task(_task(spec, package))
    assert row["episode"] == "robot_only__A__s0" and row["world"] == WORLD and row["duration"] == pytest.approx(2.0)

    # A worker whose file at the same path holds another map refuses the task.
    changed = load_map(tmp_path / "client" / WORLD)
    free = changed.free.copy()
    free[5, 5] = not free[5, 5]
    save_map_server(OccupancyGrid(free, changed.resolution, changed.origin, "plaza_ms"), tmp_path / WORLD)
    with pytest.raises(ClusterRefusal, match=r"map plaza_ms\.yaml here differs from the client's"):
        package.load()
    # A built-in world is checked against the client's hash as well.
    with pytest.raises(ClusterRefusal, match="map plaza here differs"):
        MapPackage("plaza", "0" * 64).load()


def test_a_malformed_result_is_named_not_written():
    from experiments.cluster import result_problem
    from experiments.episode import run_episode

    spec = EpisodeSpec("plaza", "robot_only", "A", 0, 1.0)
    row, series, extras = run_episode(spec)
    assert result_problem(spec, row, series, extras) == ""
    assert result_problem(spec, {**row, "episode": "x"}, series, extras) == "the row is of episode 'x'"
    assert result_problem(spec, {k: v for k, v in row.items() if k != "p_end"}, series, extras) == "missing p_end"
    assert "different lengths" in result_problem(spec, row, {**series, "t": series["t"][:-1]}, extras)
    assert result_problem(spec, row, [], extras) == "not (row, series, extras) dictionaries"
