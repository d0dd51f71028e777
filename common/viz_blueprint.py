"""The default Rerun layout for a run: the map with every layer, the curves, the event log.

The launcher sends it once into the run's recording (``common.viz.publish_blueprint``), or any
RecordingStream can send it::

    from common.viz_blueprint import send_blueprint, default_blueprint
    send_blueprint(recording)                     # make it the active and default layout
    default_blueprint().save("srs-search", "layout.rbl")

Layout: a big Spatial2DView of ``world/**`` on the left; on the right, progress curves
(``plots/progress/**``), planner timings (``plots/planner/**``) and the ``events`` text log.
`SCREENSHOT_VIEWS` are the single-view layouts `srs screenshot` renders besides the full one.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from common.viz import APP_ID


def world_view(name: str = "World (map frame, y up)") -> rrb.Spatial2DView:
    return rrb.Spatial2DView(name=name, origin="/world", contents="$origin/**")


def progress_view() -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name="Search progress", origin="/plots/progress", contents="$origin/**")


def planner_view() -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name="Planner", origin="/plots/planner", contents="$origin/**")


def events_view() -> rrb.TextLogView:
    return rrb.TextLogView(name="Events", origin="/events", contents="$origin/**")


def time_panel() -> rrb.TimePanel:
    # "following" keeps the cursor on the newest data: live it shows the present, and a viewer
    # opening a finished recording (or `srs screenshot`) shows its end.
    return rrb.TimePanel(timeline="sim_time", play_state="following", state="collapsed")


def default_blueprint() -> rrb.Blueprint:
    """World view (about 2/3 of the width) beside the plots and the event log."""
    return rrb.Blueprint(
        rrb.Horizontal(
            world_view(),
            rrb.Vertical(progress_view(), planner_view(), events_view(), row_shares=[2, 2, 1]),
            column_shares=[2, 1],
        ),
        time_panel(),
        collapse_panels=True,
    )


# name -> blueprint factory, for `srs screenshot` (one PNG each).
SCREENSHOT_VIEWS = {
    "overview": default_blueprint,
    "world": lambda: rrb.Blueprint(world_view(), time_panel(), collapse_panels=True),
    "progress": lambda: rrb.Blueprint(rrb.Vertical(progress_view(), planner_view()), time_panel(), collapse_panels=True),
    "events": lambda: rrb.Blueprint(events_view(), time_panel(), collapse_panels=True),
}


def send_blueprint(recording, blueprint: rrb.Blueprint | None = None) -> None:
    """Send the (default) blueprint to a RecordingStream, as the active and default layout."""
    recording.send_blueprint(blueprint or default_blueprint(), make_active=True, make_default=True)


def save_blueprint(path, blueprint: rrb.Blueprint | None = None, app_id: str = APP_ID) -> None:
    """Write a .rbl file (a viewer loading it with a recording of ``app_id`` uses that layout)."""
    (blueprint or default_blueprint()).save(app_id, str(path))
