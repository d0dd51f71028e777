"""`srs experiment --cluster tcp://HOST:8786`: episodes on the workers of a Dask distributed scheduler.

Any Dask deployment serves: ``dask scheduler`` and ``dask worker`` started by hand or by ``sbatch``,
dask-jobqueue's SLURMCluster / PBSCluster, Dask on Kubernetes (docs/experiments.md). The workers
need this project installed (``pip install 'srs-search[cluster]'``), not its files or maps: each
task (`EpisodeTask`) carries the episode, its effective config and its map, each checked by hash
on the worker, and the result comes back to this process, which writes the results folder exactly
as in process (`experiments.records`), so resuming and the manifest work the same::

    info = run_on_cluster("tcp://127.0.0.1:8786", specs, config_for, on_result, on_failure, heartbeat)

What a worker refuses, with an error that says why:

* another version of the project (`project_identity`: package version and a hash of its source
  files, Python and the numeric libraries; the git commit is shown, not compared, since an
  installed package has none). Workers are asked first (``Client.run``) and a refused one gets no
  episode; the task checks again in case a worker was replaced at the same address.
* a config whose hash does not match the one sent, or a map whose hash differs from the client's:
  a built-in world or a file at the same path on the worker that loads differently. A map given
  by path that the worker does not have is rebuilt from the content sent with the task
  (`common.world.maps.map_files`), in a cache folder per map hash.

At most as many episodes are submitted as the accepted workers have threads (start workers with
``--nthreads 1``: one episode per process), so a worker holds only the episode it runs; when a
worker dies the scheduler runs that episode again elsewhere (Dask's ``allowed-failures``, 3 by
default), which is seen in the tasks' start events and reported (``retried``). Workers that join
later are checked and used; episodes still waiting for a worker that left are submitted again.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import json
import logging
import os
import platform
import socket
import tempfile
import time
import uuid
import zlib
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from experiments.setups import EpisodeSpec

log = logging.getLogger("srs.experiment")

EVENT_TOPIC = "srs-episode-start"  # a task's start event (run, episode, worker): retries show as repeats
CONNECT_TIMEOUT_S = 20.0
POLL_S = 0.2  # s between looks at the running episodes and the workers
WAITING_LINE_S = 60.0  # s between "waiting for workers" lines
PACKAGES = ("app", "common", "services", "deploy", "experiments")  # as [tool.setuptools.packages.find]
SOURCE_SUFFIXES = {".py", ".toml", ".json5", ".html", ".js", ".css"}  # the code and its package data
COMPARED = ("package", "source", "python", "numpy", "scipy", "numba")  # what must match (the commit is informative)
REPO = Path(__file__).resolve().parents[1]


class ClusterRefusal(RuntimeError):
    """A worker cannot run this task as the client would: another project version, config or map."""


# ----- what must match ----------------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def project_identity() -> dict[str, str]:
    """This process's project: package version, source hash, Python and numeric library versions, git commit."""
    import numba
    import numpy
    import scipy

    digest = hashlib.sha256()
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*")):
            if path.suffix in SOURCE_SUFFIXES and "__pycache__" not in path.parts and path.is_file():
                digest.update(path.relative_to(REPO).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    try:
        version = importlib.metadata.version("srs-search")
    except importlib.metadata.PackageNotFoundError:
        version = "not installed"
    from experiments.records import git_commit

    return {"package": version, "source": digest.hexdigest(), "python": ".".join(platform.python_version_tuple()[:2]),
            "numpy": numpy.__version__, "scipy": scipy.__version__, "numba": numba.__version__,
            "commit": git_commit() or "none", "host": socket.gethostname()}


def identity_difference(ours: dict[str, str], theirs: dict[str, str]) -> str:
    """'' when the two may run each other's episodes, else what differs (for the error message)."""
    diffs = [f"{k} {theirs.get(k, '?')[:12]} (here {ours.get(k, '?')[:12]})" for k in COMPARED if theirs.get(k) != ours.get(k)]
    if not diffs:
        return ""
    return (f"another version of srs-search: {', '.join(diffs)}; commit {theirs.get('commit', '?')[:12]} "
            f"(here {ours.get('commit', '?')[:12]}): install the same version on every worker")


def config_hash(cfg: dict) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()


def map_fingerprint(grid) -> str:
    """The grid and its named origins (the content hash alone leaves out where episodes may start)."""
    origins = json.dumps(sorted((k, list(v)) for k, v in grid.origins.items()))
    return hashlib.sha256(f"{grid.content_hash}|{origins}".encode()).hexdigest()


# ----- what travels with a task -------------------------------------------------------------------

@dataclass(frozen=True)
class MapPackage:
    """A map as the client loaded it: its name or path, hash and (for a map given by path) its files, compressed."""

    world: str
    fingerprint: str
    files: tuple[tuple[str, bytes], ...] = ()

    @classmethod
    def of(cls, world: str) -> "MapPackage":
        from common.world.maps import load_map, map_files

        files = tuple((name, zlib.compress(data, 6)) for name, data in sorted(map_files(world).items()))
        return cls(world, map_fingerprint(load_map(world)), files)

    def load(self, cache: Path | None = None):
        """The grid on this machine: its own copy if it has one (refused if it differs), else rebuilt from the files."""
        from common.world.maps import builtin_worlds

        where = f"worker {socket.gethostname()}"
        if not self.files or Path(self.world).exists():
            if not self.files and self.world not in builtin_worlds():
                raise ClusterRefusal(f"{where} has no built-in world {self.world!r}")
            grid = _load_cached(self.world)
            if map_fingerprint(grid) != self.fingerprint:
                raise ClusterRefusal(f"{where}: map {self.world} here differs from the client's (hash "
                                     f"{map_fingerprint(grid)[:12]}, the client's {self.fingerprint[:12]}): give every "
                                     "machine the same file, or remove it here so that the client's copy is used")
            return grid
        folder = (cache or Path(tempfile.gettempdir()) / "srs-cluster-maps") / self.fingerprint[:16]
        folder.mkdir(parents=True, exist_ok=True)
        for name, data in self.files:
            target = folder / name
            if not target.exists():
                tmp = folder / f".{name}.{os.getpid()}.tmp"  # several worker processes may share the folder
                tmp.write_bytes(zlib.decompress(data))
                tmp.replace(target)
        grid = _load_cached(str(folder / Path(self.world).name))
        if map_fingerprint(grid) != self.fingerprint:
            raise ClusterRefusal(f"{where}: the map sent with the task loads with hash {map_fingerprint(grid)[:12]}, "
                                 f"not the client's {self.fingerprint[:12]} ({folder})")
        return grid


_GRIDS: dict[str, Any] = {}  # this worker's loaded maps by path or name (the fingerprint is checked on every use)


def _load_cached(world: str):
    from common.world.maps import load_map

    key = f"{world}|{Path(world).stat().st_mtime_ns if Path(world).exists() else ''}"  # a file edited since: reloaded
    if key not in _GRIDS:
        _GRIDS[key] = load_map(world)
    return _GRIDS[key]


@dataclass(frozen=True)
class EpisodeTask:
    """Everything a worker needs to run an episode as this process would."""

    spec: EpisodeSpec
    config: dict
    config_hash: str
    map: MapPackage
    project: dict[str, str]
    run: str  # this invocation's token (its start events among other runs' on a shared scheduler)


def run_task(task: EpisodeTask) -> tuple[dict, dict, dict]:
    """On a worker: check the project, config and map, then run the episode; (row, series, extras)."""
    from experiments.episode import simulate_episode

    why = identity_difference(task.project, project_identity())
    if why:
        raise ClusterRefusal(f"worker {socket.gethostname()} runs {why}")
    if config_hash(task.config) != task.config_hash:
        raise ClusterRefusal(f"worker {socket.gethostname()}: the config of {task.spec.episode_id} arrived altered")
    grid = task.map.load()
    try:
        from distributed import get_worker

        worker = get_worker()
        worker.log_event(EVENT_TOPIC, {"run": task.run, "episode": task.spec.episode_id, "worker": worker.address,
                                       "name": str(worker.name)})
    except ValueError:  # not inside a worker (called directly)
        pass
    row, series, extras, _ = simulate_episode(task.spec, cfg=task.config, grid=grid)
    return row, series, extras


# ----- the client ---------------------------------------------------------------------------------

def result_problem(spec: EpisodeSpec, row: Any, series: Any, extras: Any) -> str:
    """'' if a worker's result has the shape of this episode's record (`experiments.records`), else what is wrong."""
    from experiments.records import RESULT_FIELDS, SERIES_FIELDS

    if not isinstance(row, dict) or not isinstance(series, dict) or not isinstance(extras, dict):
        return "not (row, series, extras) dictionaries"
    if row.get("episode") != spec.episode_id:
        return f"the row is of episode {row.get('episode')!r}"
    missing = [k for k in RESULT_FIELDS if k not in row] + [k for k in SERIES_FIELDS if k not in series]
    if missing:
        return f"missing {', '.join(missing)}"
    lengths = {len(series[k]) for k in SERIES_FIELDS}
    return "" if len(lengths) == 1 else f"series columns of different lengths {sorted(lengths)}"


def _distributed():
    try:
        import distributed
    except ModuleNotFoundError:
        raise ValueError("--cluster needs Dask: pip install 'srs-search[cluster]'") from None
    return distributed


def _worker_identity() -> dict[str, str]:
    return project_identity()


class Workers:
    """The scheduler's workers, each asked once for its project identity: accepted or refused."""

    def __init__(self, client, identity: dict[str, str]):
        self.client, self.identity = client, identity
        self.accepted: dict[str, int] = {}  # address -> threads
        self.refused: dict[str, str] = {}  # address -> why
        self.names: dict[str, str] = {}
        self.seen: set[str] = set()  # the workers there are, each asked
        self.ever_accepted: set[str] = set()

    def refresh(self) -> set[str]:
        """Ask new workers who they are; forget departed ones; the addresses that left."""
        threads = self.client.nthreads()
        alive = set(threads)
        left = self.seen - alive
        for address in left:
            log.warning("worker %s (%s) left the cluster; an episode it was running is run again elsewhere",
                        address, self.names.get(address, "?"))
            self.accepted.pop(address, None)
        self.seen &= alive
        new = sorted(alive - self.seen)
        if new:
            info = self.client.scheduler_info().get("workers", {})
            answers = self.client.run(_worker_identity, workers=new, on_error="return")
            for address in new:
                self.names[address] = str(info.get(address, {}).get("name", address))
                answer = answers.get(address)
                why = (f"cannot run srs-search code ({answer!r})" if not isinstance(answer, dict)
                       else identity_difference(self.identity, answer))
                if why:
                    self.refused[address] = why
                    log.error("worker %s (%s) refused: it runs %s", address, self.names[address], why)
                else:
                    self.accepted[address] = int(threads[address])
                    self.ever_accepted.add(address)
                    log.info("worker %s (%s) accepted, %d thread(s)", address, self.names[address], threads[address])
            self.seen |= set(new)
        return left

    @property
    def slots(self) -> int:
        return sum(self.accepted.values())


def run_on_cluster(address: str, specs: list[EpisodeSpec], config_for: Callable[[EpisodeSpec], dict],
                   on_result: Callable[[EpisodeSpec, dict, dict, dict], None],
                   on_failure: Callable[[EpisodeSpec, Any], None], heartbeat: Callable[[], None]) -> dict[str, Any]:
    """Run the episodes on the scheduler's accepted workers; results and failures go to the callbacks, in finishing order.

    Returns what the manifest keeps of the cluster: the address, the workers accepted and refused
    (with why), which worker ran each episode and the episodes that had to run again.
    """
    distributed = _distributed()
    maps = {world: MapPackage.of(world) for world in sorted({s.world for s in specs})}
    try:
        client = distributed.Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"no Dask scheduler answers at {address} ({exc})") from None
    try:
        with client:
            return ClusterRun(client, address, maps, config_for).run(specs, on_result, on_failure, heartbeat)
    except OSError as exc:  # the scheduler went away (CommClosedError is an OSError)
        raise ValueError(f"lost the Dask scheduler at {address} ({exc}); finished episodes are kept: "
                         "run the same command again to resume") from None


class ClusterRun:
    """One invocation's episodes on a scheduler: at most one per accepted worker thread in flight."""

    def __init__(self, client, address: str, maps: dict[str, MapPackage], config_for: Callable[[EpisodeSpec], dict]):
        self.client, self.address, self.maps, self.config_for = client, address, maps, config_for
        self.identity = project_identity()
        self.token = uuid.uuid4().hex[:12]
        self.workers = Workers(client, self.identity)
        self.running: dict[Any, tuple[EpisodeSpec, set[str]]] = {}  # future -> (spec, the workers it may run on)

    def run(self, specs: list[EpisodeSpec], on_result, on_failure, heartbeat) -> dict[str, Any]:
        queue = deque(specs)
        last_waiting_line = -WAITING_LINE_S
        while queue or self.running:
            left = self.workers.refresh()
            if self.workers.seen and not self.workers.ever_accepted:
                raise ValueError(f"every worker of {self.address} was refused: "
                                 + "; ".join(f"{a}: {why}" for a, why in self.workers.refused.items()))
            queue.extendleft(reversed(self._orphans(left)))
            while queue and len(self.running) < self.workers.slots:
                self._submit(queue.popleft())
            if not self.running and time.monotonic() - last_waiting_line >= WAITING_LINE_S:
                log.warning("waiting for workers on %s (%d refused)", self.address, len(self.workers.refused))
                last_waiting_line = time.monotonic()
            heartbeat()
            done = [future for future in self.running if future.done()]
            if not done:
                time.sleep(POLL_S)
            for future in done:
                spec, _ = self.running.pop(future)
                if future.status == "finished":
                    row, series, extras = future.result()
                    why = result_problem(spec, row, series, extras)
                    if why:
                        on_failure(spec, f"the worker's result is malformed: {why}")
                    else:
                        on_result(spec, row, series, extras)
                elif future.status == "error":  # raised on the worker, or KilledWorker: too many workers died under it
                    on_failure(spec, f"{type(future.exception()).__name__}: {future.exception()}")
                else:
                    on_failure(spec, f"the scheduler dropped it ({future.status})")
                future.release()
        return self.report()

    def _submit(self, spec: EpisodeSpec) -> None:
        cfg = self.config_for(spec)
        task = EpisodeTask(spec, cfg, config_hash(cfg), self.maps[spec.world], self.identity, self.token)
        allowed = set(self.workers.accepted)
        future = self.client.submit(run_task, task, key=f"srs-episode-{spec.episode_id}-{self.token}",
                                    workers=sorted(allowed), allow_other_workers=False, pure=False)
        self.running[future] = (spec, allowed)

    def _orphans(self, left: set[str]) -> list[EpisodeSpec]:
        """Episodes still waiting for workers that all left: cancelled, to be submitted for the workers there are."""
        orphans = []
        for future, (spec, allowed) in list(self.running.items()):
            if left and not allowed & set(self.workers.accepted) and future.status == "pending":
                self.client.cancel(future)
                del self.running[future]
                orphans.append(spec)
        return orphans

    def report(self) -> dict[str, Any]:
        # The scheduler keeps the last distributed.admin.low-level-log-length events (1000 by default) of a topic:
        # beyond that many episodes in one run, the earliest fall out of ran_on (the results do not depend on it).
        starts: dict[str, list[str]] = {}
        for _, event in self.client.get_events(EVENT_TOPIC):
            if isinstance(event, dict) and event.get("run") == self.token:
                starts.setdefault(event["episode"], []).append(event["name"])
        retried = {episode: names for episode, names in sorted(starts.items()) if len(names) > 1}
        for episode, names in retried.items():
            log.warning("episode %s ran %d times (on %s): a worker was lost under it", episode, len(names),
                        ", ".join(names))
        workers = self.workers
        return {"address": self.address, "accepted": sorted(workers.names[a] for a in workers.ever_accepted),
                "refused": {workers.names[a]: why for a, why in workers.refused.items()}, "retried": retried,
                "ran_on": {episode: names[-1] for episode, names in sorted(starts.items())}}
