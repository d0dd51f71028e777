"""`srs screenshot FILE.rrd --out DIR`: render views of a recording to PNG, headless.

    srs screenshot run.rrd --out docs/img                 # overview.png, world.png, progress.png, events.png
    srs screenshot run.rrd --out /tmp/shots --views world --size 1920x1080

Each view is a layout from `common.viz_blueprint.SCREENSHOT_VIEWS`, merged as a blueprint into a
temporary copy of the recording and rendered by ``rerun --headless --screenshot-to`` (one frame,
time cursor at the end of the recording). The viewer decodes the PNG cell layers asynchronously,
so on a slow machine a frame can occasionally miss one; render again if it does. Needs a Vulkan driver: on Debian
``apt-get install mesa-vulkan-drivers libvulkan1`` (software rendering, ~2 s a view).
"""

from __future__ import annotations

import argparse
import glob
import os
import subprocess
import tempfile
from pathlib import Path

# Debian's software Vulkan driver (llvmpipe) registers itself here; without any ICD, rerun cannot render.
VULKAN_ICD_GLOBS = ("/usr/share/vulkan/icd.d/*.json", "/etc/vulkan/icd.d/*.json")


def vulkan_available() -> str:
    """'' when a Vulkan loader and driver are installed, else why not (for errors and test skips)."""
    loader = any(Path(d, "libvulkan.so.1").exists() for d in ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu",
                                                               "/usr/lib64", "/usr/lib"))
    if not loader:
        return "no Vulkan loader (libvulkan.so.1): apt-get install libvulkan1 mesa-vulkan-drivers"
    if not any(glob.glob(pattern) for pattern in VULKAN_ICD_GLOBS):
        return "no Vulkan driver (ICD) installed: apt-get install mesa-vulkan-drivers"
    return ""


def render_views(rrd: str | Path, out_dir: str | Path, views: list[str] | None = None, size: str = "1280x800",
                 timeout_s: float = 120.0) -> list[Path]:
    """Render each named view of the recording to ``out_dir/<view>.png``; returns the files written."""
    import rerun.chunk

    from common.viz import VizError, rerun_binary
    from common.viz_blueprint import SCREENSHOT_VIEWS, save_blueprint

    rrd = Path(rrd)
    if not rrd.is_file():
        raise VizError(f"{rrd}: no such recording")
    views = views or list(SCREENSHOT_VIEWS)
    unknown = [v for v in views if v not in SCREENSHOT_VIEWS]
    if unknown:
        raise VizError(f"unknown view(s) {', '.join(unknown)}; known: {', '.join(SCREENSHOT_VIEWS)}")
    why = vulkan_available()
    if why:
        raise VizError(f"cannot render headless: {why}")
    recordings = rerun.chunk.RrdReader(rrd).recordings()
    if not recordings:
        raise VizError(f"{rrd}: holds no recording")
    app_id = recordings[0].application_id  # a blueprint applies to recordings of its application id
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    # Only errors: the viewer otherwise shows its log lines as notifications over the picture.
    env = {**os.environ, "RUST_LOG": "error"}
    with tempfile.TemporaryDirectory(prefix="srs-shot-") as tmp:
        for view in views:
            layout = Path(tmp, f"{view}.rbl")
            save_blueprint(layout, SCREENSHOT_VIEWS[view](), app_id=app_id)
            # A layout merged into the file wins over the recording's own; one loaded beside it may not.
            merged = Path(tmp, f"{view}.rrd")
            _run([rerun_binary(), "rrd", "merge", str(rrd), str(layout), "-o", str(merged)], env, timeout_s, f"merge {view}")
            target = out_dir / f"{view}.png"
            target.unlink(missing_ok=True)
            result = _run([rerun_binary(), "--headless", "--window-size", size, "--screenshot-to", str(target), str(merged)],
                          env, timeout_s, f"render {view}")
            if not target.is_file():
                raise VizError(f"rerun wrote no screenshot for view {view!r}:\n{(result.stdout + result.stderr)[-2000:]}")
            written.append(target)
    return written


def _run(args: list[str], env: dict, timeout_s: float, what: str) -> subprocess.CompletedProcess:
    from common.viz import VizError

    result = subprocess.run(args, capture_output=True, text=True, timeout=timeout_s, env=env)
    if result.returncode != 0:
        raise VizError(f"rerun could not {what} (exit {result.returncode}):\n{(result.stdout + result.stderr)[-2000:]}")
    return result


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
        description="Render views of a recording (.rrd) to PNG files without a display: the default layout "
                    "(overview) and single views (world, progress, events), at the end of the recording. "
                    "Needs a Vulkan driver (Debian: mesa-vulkan-drivers libvulkan1).")
    p.add_argument("rrd", metavar="FILE.rrd", help="recording to render (e.g. saved by `srs demo` or --viewer save)")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for <view>.png")
    p.add_argument("--views", metavar="LIST", help="comma-separated views (default: overview,world,progress,events)")
    p.add_argument("--size", default="1280x800", metavar="WxH", help="window size in logical points (default 1280x800)")
    p.set_defaults(func=_cmd_screenshot)
