"""The run's Rerun processes: the headless gRPC server, the viewer modes, saving and verifying .rrd files.

Every process of a run logs into ONE recording hosted by ONE headless gRPC server, which the
launcher starts for the viewer mode the user chose (`viewer_setup`); the services find it through
SRS_RERUN_URL and SRS_RECORDING_ID (`common.viz.logger.VizLogger.from_env`)::

    recording_id = new_recording_id()                 # common.viz.logger
    server, url, finalize = viewer_setup("save", "run.rrd", port=9876, recording_id=recording_id)
    ... start the services with SRS_RERUN_URL=url, SRS_RECORDING_ID=recording_id ...
    ... stop the services (their loggers flush on exit) ...
    path = finalize()                                 # "run.rrd" with the default layout, verified by `rerun rrd verify`

Every process started here runs the real ``rerun`` executable in its own process group, and
`stop_server` signals the whole group, so nothing is left behind.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import Callable

from common.transport.net import free_tcp_port
from common.viz import VizError
from common.viz.params import VIZ

log = logging.getLogger("srs.viz")


def rerun_binary() -> str:
    """The real Rerun executable (not the .venv/bin/rerun Python wrapper, which would leave it orphaned)."""
    try:
        import rerun_cli

        candidate = Path(rerun_cli.__file__).parent / "rerun"
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found is None:
        raise VizError("no rerun executable: install rerun-sdk (pip install rerun-sdk==0.41.0)")
    return found


def grpc_url(port: int, host: str = "127.0.0.1") -> str:
    """The URL loggers and viewers connect to for a Rerun gRPC server on host:port."""
    return f"rerun+http://{host}:{port}/proxy"


def server_unreachable(url: str, timeout: float = 2.0) -> str:
    """'' if a TCP connection to the host:port of a rerun+http(s):// URL succeeds, else why not."""
    from urllib.parse import urlparse

    parsed = urlparse(url.replace("rerun+", "", 1))
    if not parsed.hostname or not parsed.port:
        return f"{url!r} is not a rerun+http://HOST:PORT/proxy URL"
    try:
        with socket.create_connection((parsed.hostname, parsed.port), timeout=timeout):
            return ""
    except OSError as exc:
        return f"no Rerun server at {parsed.hostname}:{parsed.port} ({exc.strerror or exc})"


def wait_for_port(proc: subprocess.Popen, port: int, timeout: float, what: str, log_path: Path | None) -> None:
    """Return once ``proc`` accepts connections on 127.0.0.1:port; VizError (with the tail of its log) if it
    exits first, or (after stopping it) if it does not listen within ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            tail = log_path.read_text(errors="replace")[-2000:] if log_path and log_path.exists() else ""
            raise VizError(f"{what} exited with code {proc.returncode} before listening on port {port}\n{tail}")
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    stop_server(proc)
    raise VizError(f"{what} did not listen on port {port} within {timeout:.0f} s")


def start_rerun(args: list[str], log_path: Path | None, env: dict[str, str] | None = None) -> subprocess.Popen:
    """Start ``rerun *args`` with its output appended to log_path (or discarded), in its own session
    (process group), so that stop_server can signal it and anything it starts."""
    out = open(log_path, "ab") if log_path else subprocess.DEVNULL
    try:
        return subprocess.Popen([rerun_binary(), *args], stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True, env={**os.environ, **(env or {})})
    finally:
        if log_path:
            out.close()


def start_server(port: int, *, memory_limit: str | None = None, web_viewer_port: int | None = None,
                 log_path: str | Path | None = None, timeout: float = 15.0) -> subprocess.Popen:
    """A headless Rerun gRPC server on 127.0.0.1:port (with the web viewer on web_viewer_port if given),
    running once it accepts connections. Stop it with `stop_server`."""
    memory_limit = memory_limit or VIZ.defaults()["server_memory_limit"]
    args = ["--bind", "127.0.0.1", "--port", str(port), "--server-memory-limit", memory_limit, "--hide-welcome-screen"]
    args = (["--serve-web", "--web-viewer-port", str(web_viewer_port)] if web_viewer_port else ["--serve-grpc"]) + args
    log_path = Path(log_path) if log_path else None
    proc = start_rerun(args, log_path)
    wait_for_port(proc, port, timeout, "rerun server", log_path)
    return proc


def stop_server(proc: subprocess.Popen | None, timeout: float = 3.0) -> None:
    """Stop a process started here and its whole process group: SIGTERM, then SIGKILL after ``timeout``."""
    if proc is None:
        return
    for sig in (signal.SIGTERM, signal.SIGKILL):
        if not _group_alive(proc):
            return
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and _group_alive(proc):
            time.sleep(0.05)


def _group_alive(proc: subprocess.Popen) -> bool:
    proc.poll()  # reap the leader if it has exited, or it would count as alive
    try:
        os.killpg(proc.pid, 0)
    except ProcessLookupError:
        return False
    return True


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def default_viewer_mode() -> str:
    """'spawn' when a display exists, else 'save' (what `make demo` does)."""
    return "spawn" if has_display() else "save"


class _Saver:
    """Pulls everything the server holds into a stream file, then finalises it into a verified .rrd.

    A file streamed by ``rerun --save`` has no footer (``rerun rrd verify`` refuses it) until
    ``rerun rrd optimize`` rewrites it, which also compacts the chunks.
    """

    def __init__(self, url: str, path: Path, log_path: Path | None):
        self.path = path
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.stream = path.with_name(path.name + ".stream.rrd")
        self.stream.unlink(missing_ok=True)
        self.log_path = log_path
        # The puller also listens for SDKs (a rerun viewer always does): keep it on loopback, on a free port.
        self.proc = start_rerun(["--save", str(self.stream), "--bind", "127.0.0.1", "--port", str(free_tcp_port()), url], log_path)

    def finalize(self, settle_s: float = 1.0, timeout_s: float = 30.0) -> Path:
        # Everything logged has reached the server by now (the loggers flushed on close); wait until
        # the stream file stops growing, which is when the puller has written all of it.
        deadline = time.monotonic() + timeout_s
        last, stable_since = -1, time.monotonic()
        while time.monotonic() < deadline:
            size = self.stream.stat().st_size if self.stream.exists() else 0
            if size != last:
                last, stable_since = size, time.monotonic()
            elif size > 0 and time.monotonic() - stable_since >= settle_s:
                break
            time.sleep(0.1)
        stop_server(self.proc)
        if not self.stream.exists() or self.stream.stat().st_size == 0:
            raise VizError(f"no data reached {self.stream}: did any service log to the server?")
        optimize_rrd(self.stream, self.path)
        verify_rrd(self.path)
        self.stream.unlink()
        return self.path


def optimize_rrd(source: str | Path, target: str | Path) -> None:
    """`rerun rrd optimize source -o target` (writes the footer a streamed file lacks)."""
    result = subprocess.run([rerun_binary(), "rrd", "optimize", str(source), "-o", str(target)],
                            capture_output=True, text=True, timeout=300)
    if result.returncode != 0:
        raise VizError(f"rerun rrd optimize {source} failed: {result.stderr[-2000:]}")


def verify_rrd(path: str | Path) -> None:
    """Raise VizError unless `rerun rrd verify` accepts the file."""
    result = subprocess.run([rerun_binary(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=300)
    if result.returncode != 0:
        raise VizError(f"rerun rrd verify {path} failed: {(result.stdout + result.stderr)[-2000:]}")


def _spawn_viewer(url: str, log_path: Path | None) -> subprocess.Popen:
    if not has_display():
        raise VizError("--viewer spawn needs a display (DISPLAY or WAYLAND_DISPLAY); use --viewer save FILE or web")
    # The native viewer connects to the run's server; closing it never affects the run.
    return start_rerun(["--connect", url, "--port", str(free_tcp_port()), "--bind", "127.0.0.1"], log_path)


VIEWER_MODES = ("spawn", "connect", "web", "save", "none")


def viewer_setup(mode: str, arg: str | None = None, port: int = 9876, *, save_path: str | Path | None = None,
                 log_dir: str | Path | None = None, web_viewer_port: int = 9090, recording_id: str | None = None
                 ) -> tuple[subprocess.Popen | None, str | None, Callable[[], Path | None]]:
    """Host the run's Rerun server for a viewer mode; returns (server process, URL for SRS_RERUN_URL, finalize).

    * ``spawn``: headless server + a native viewer connected to it (needs a display);
    * ``connect URL``: no local server, the services log to URL (a viewer or server elsewhere);
    * ``web``: server with the web viewer on http://127.0.0.1:<web_viewer_port>;
    * ``save FILE``: headless server, everything saved to FILE;
    * ``none``: no visualisation (URL None: do not set SRS_RERUN_URL).

    ``save_path`` additionally saves the recording in spawn or web mode. With ``recording_id``, the
    default blueprint is sent into that recording once the server runs
    (`common.viz.blueprint.publish_blueprint`). ``finalize()``, called after the services have
    stopped, stops the server (a spawned viewer stays open with its data), finalises the saved
    file so that ``rerun rrd verify`` accepts it, and returns its path (or None when nothing is saved).
    """
    if mode not in VIEWER_MODES:
        raise VizError(f"viewer mode {mode!r}: expected one of {', '.join(VIEWER_MODES)}")
    log_dir = Path(log_dir) if log_dir else None
    if log_dir:
        log_dir.mkdir(parents=True, exist_ok=True)
    logs = (lambda name: log_dir / name) if log_dir else (lambda name: None)
    if mode == "none":
        return None, None, lambda: None
    if mode == "connect":
        if not arg:
            raise VizError("--viewer connect needs a URL, e.g. rerun+http://192.168.1.10:9876/proxy")
        url = grpc_url(int(arg)) if arg.isdigit() else arg
        if recording_id:
            from common.viz.blueprint import publish_blueprint  # imports rerun: only when it is needed

            publish_blueprint(url, recording_id)
        return None, url, lambda: None
    if mode == "save":
        if not arg:
            raise VizError("--viewer save needs a FILE.rrd")
        save_path = arg
    server = start_server(port, web_viewer_port=web_viewer_port if mode == "web" else None, log_path=logs("rerun_server.log"))
    url = grpc_url(port)
    try:
        viewer = _spawn_viewer(url, logs("rerun_viewer.log")) if mode == "spawn" else None
        saver = _Saver(url, Path(save_path), logs("rerun_saver.log")) if save_path else None
        if recording_id:
            from common.viz.blueprint import publish_blueprint

            publish_blueprint(url, recording_id)
    except Exception:
        stop_server(server)
        raise
    if mode == "web":
        log.info("Rerun web viewer: %s", web_viewer_url(web_viewer_port, url))
    if viewer is not None:
        log.info("Rerun viewer started (pid %d); closing it does not affect the run", viewer.pid)

    def finalize() -> Path | None:
        try:
            return saver.finalize() if saver else None
        finally:
            stop_server(server)
    return server, url, finalize


def web_viewer_url(web_viewer_port: int, url: str) -> str:
    """The page to open for --viewer web (the web viewer, pointed at the run's gRPC server)."""
    from urllib.parse import quote

    return f"http://127.0.0.1:{web_viewer_port}/?url={quote(url, safe='')}"
