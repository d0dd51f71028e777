"""`srs screenshot FILE.rrd --out DIR`: render a recording's views to PNG, headless.

    srs screenshot run.rrd --out docs/img                 # overview.png, world.png, progress.png, plan_time.png, nodes.png, events.png
    srs screenshot run.rrd --out /tmp/shots --views world,overview --size 1920x1080

A headless Rerun viewer (``rerun --headless``) loads an optimized copy of the recording — with
the default layout of `common.viz.blueprint` merged in when the file has none — and is driven through Rerun's
ViewerClient: wait until everything is loaded, put the time cursor at the end of ``sim_time``,
then capture the whole window (``overview``) and each view of the layout by name
(`common.viz.blueprint.VIEW_NAMES`). Waiting for the load matters: ``--screenshot-to`` alone can
capture a viewer that has not read the file yet. Needs a Vulkan driver: on Debian
``apt-get install mesa-vulkan-drivers libvulkan1`` (software rendering, a few seconds a recording).
"""

from __future__ import annotations

import argparse
import glob
import tempfile
import time
from pathlib import Path

# Debian's software Vulkan driver (llvmpipe) registers itself here; without any ICD, rerun cannot render.
VULKAN_ICD_GLOBS = ("/usr/share/vulkan/icd.d/*.json", "/etc/vulkan/icd.d/*.json")
LIBRARY_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib")
OVERVIEW = "overview"  # the whole viewer window with the default layout


def vulkan_available() -> str:
    """'' when a Vulkan loader and driver are installed, else why not (for errors and test skips)."""
    if not any(Path(d, "libvulkan.so.1").exists() for d in LIBRARY_DIRS):
        return "no Vulkan loader (libvulkan.so.1): apt-get install libvulkan1 mesa-vulkan-drivers"
    if not any(glob.glob(pattern) for pattern in VULKAN_ICD_GLOBS):
        return "no Vulkan driver (ICD) installed: apt-get install mesa-vulkan-drivers"
    return ""


def render_views(rrd: str | Path, out_dir: str | Path, views: list[str] | None = None, size: str = "1280x800",
                 timeout_s: float = 60.0) -> list[Path]:
    """Render the named views (default: overview and every view of the layout) to ``out_dir/<view>.png``."""
    import rerun.chunk
    from rerun.experimental import ViewerClient

    from common.transport.net import free_tcp_port as free_port
    from common.viz.blueprint import VIEW_NAMES, default_blueprint, save_blueprint
    from common.viz import VizError
    from common.viz.server import grpc_url, rerun_binary, start_rerun, stop_server, wait_for_port

    rrd = Path(rrd)
    if not rrd.is_file():
        raise VizError(f"{rrd}: no such recording")
    known = [OVERVIEW, *VIEW_NAMES]
    views = views or known
    unknown = [v for v in views if v not in known]
    if unknown:
        raise VizError(f"unknown view(s) {', '.join(unknown)}; known: {', '.join(known)}")
    why = vulkan_available()
    if why:
        raise VizError(f"cannot render headless: {why}")
    reader = rerun.chunk.RrdReader(rrd)
    recordings = reader.recordings()
    if not recordings:
        raise VizError(f"{rrd}: holds no recording")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="srs-shot-") as tmp:
        inputs = [str(rrd)]
        if not reader.blueprints():
            # A blueprint applies to recordings of its application id; merged into the copy, it is the layout.
            layout = Path(tmp, "layout.rbl")
            save_blueprint(layout, default_blueprint(), app_id=recordings[0].application_id)
            inputs.append(str(layout))
        # An optimized copy: the viewer drew none of the per-cell images of a file written by rr.save
        # with thousands of small chunks, and draws them all once the chunks are compacted.
        source = Path(tmp, "view.rrd")
        _rerun_checked([rerun_binary(), "rrd", "optimize", *inputs, "-o", str(source)], timeout_s)
        port = free_port()
        viewer = start_rerun(["--headless", "--window-size", size, "--bind", "127.0.0.1", "--port", str(port),
                         "--hide-welcome-screen", str(source)], Path(tmp, "viewer.log"),
                        # Only errors: the viewer shows its log lines as notifications over the picture.
                        env={"RUST_LOG": "error"})
        try:
            wait_for_port(viewer, port, timeout_s, "headless rerun viewer", Path(tmp, "viewer.log"))
            client = ViewerClient.connect(grpc_url(port))
            state = _wait_loaded(client, timeout_s, rrd)
            timeline = next((t for r in state.recordings for t in r.timelines if t.name == "sim_time"), None)
            if timeline is not None:
                client.set_time("sim_time", duration=timeline.end / 1e9, play_state="paused")
            view_ids = {view.name: view.view_id for view in state.views}
            _wait_until_painted(client)
            written = []
            for view in views:
                view_id = None if view == OVERVIEW else view_ids.get(VIEW_NAMES[view])
                if view != OVERVIEW and view_id is None:
                    raise VizError(f"{rrd}: its layout has no view named {VIEW_NAMES[view]!r} (views: {sorted(view_ids)})")
                target = out_dir / f"{view}.png"
                target.write_bytes(client.take_screenshot(view_id))
                written.append(target)
        finally:
            stop_server(viewer)
    return written


SETTLE_FRAMES = 12  # plots are filled in over several frames after a load or a time jump


def _wait_until_painted(client) -> None:
    """Paint small frames until two in a row are identical (or SETTLE_FRAMES), so every view is complete."""
    previous = None
    for _ in range(SETTLE_FRAMES):
        frame = client.take_screenshot(None, max_size=400)
        if frame == previous:
            return
        previous = frame


def _wait_loaded(client, timeout_s: float, rrd: Path):
    from common.viz import VizError

    deadline = time.monotonic() + timeout_s
    while True:
        state = client.get_state()
        # A recording with no timelines yet is still arriving (ViewerClient.get_state's documentation).
        if not state.loading and state.recordings and all(r.timelines for r in state.recordings) and state.views:
            return state
        if time.monotonic() > deadline:
            raise VizError(f"the headless viewer did not finish loading {rrd} within {timeout_s:.0f} s")
        time.sleep(0.1)


def _rerun_checked(args: list[str], timeout_s: float) -> None:
    import subprocess

    from common.viz import VizError

    result = subprocess.run(args, capture_output=True, text=True, timeout=timeout_s)
    if result.returncode != 0:
        raise VizError(f"{' '.join(args[1:3])} failed (exit {result.returncode}):\n{(result.stdout + result.stderr)[-2000:]}")


def _cmd_screenshot(args: argparse.Namespace) -> int:
    from common.viz import VizError

    try:
        files = render_views(args.rrd, args.out, args.views.split(",") if args.views else None, args.size)
    except VizError as exc:
        print(f"srs screenshot: {exc}")
        return 1
    for path in files:
        print(path)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "screenshot", help="render views of a Rerun recording to PNG (headless)",
        description="Render a recording (.rrd) to PNG files without a display: the whole default layout (overview) "
                    "and each of its views (world, progress, plan_time, nodes, events), at the end of the recording. "
                    "Needs a Vulkan driver (Debian: mesa-vulkan-drivers libvulkan1).")
    p.add_argument("rrd", metavar="FILE.rrd", help="recording to render (e.g. saved by `srs demo` or --viewer save)")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for <view>.png")
    p.add_argument("--views", metavar="LIST", help="comma-separated views (default: overview,world,progress,plan_time,nodes,events)")
    p.add_argument("--size", default="1280x800", metavar="WxH", help="window size in logical points (default 1280x800)")
    p.set_defaults(func=_cmd_screenshot)
