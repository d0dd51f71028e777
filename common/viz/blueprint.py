"""The default Rerun layout for a run: the map with every layer, the curves, the event log.

The launcher sends it once into the run's recording (`publish_blueprint`, which
`common.viz.server.viewer_setup` calls), or any RecordingStream can send it::

    from common.viz.blueprint import publish_blueprint, send_blueprint, default_blueprint
    publish_blueprint(url, recording_id)          # into the run's recording on the server at url
    send_blueprint(recording)                     # make it the active and default layout of a stream
    default_blueprint().save("srs-search", "layout.rbl")

Layout: a big Spatial2DView of ``world/**`` on the left; on the right, progress curves
(``plots/progress/**``), planning time and tree size (``plots/planner/*``) and the ``events``
text log; the time panel follows the newest data.
`VIEW_NAMES` names each view (`srs screenshot` renders the whole layout and each view by name).
"""

from __future__ import annotations

import rerun.blueprint as rrb

from common.viz.frame import APP_ID, TIMELINE


# short name -> the view's title in the default layout
VIEW_NAMES = {"world": "World (map frame, y up)", "progress": "Search progress", "plan_time": "Planning time (ms)",
              "nodes": "S-RRT* nodes", "events": "Events"}


def world_view() -> rrb.Spatial2DView:
    return rrb.Spatial2DView(name=VIEW_NAMES["world"], origin="/world", contents="$origin/**")


def progress_view() -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name=VIEW_NAMES["progress"], origin="/plots/progress", contents="$origin/**")


def plan_time_view() -> rrb.TimeSeriesView:
    # Its own plot: milliseconds and node counts differ by orders of magnitude.
    return rrb.TimeSeriesView(name=VIEW_NAMES["plan_time"], origin="/plots/planner/plan_time_ms", contents="$origin/**")


def nodes_view() -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name=VIEW_NAMES["nodes"], origin="/plots/planner/nodes", contents="$origin/**")


def events_view() -> rrb.TextLogView:
    return rrb.TextLogView(name=VIEW_NAMES["events"], origin="/events", contents="$origin/**")


def time_panel() -> rrb.TimePanel:
    # "following" keeps the cursor on the newest data: live it shows the present, and a viewer
    # opening a finished recording (or `srs screenshot`) shows its end.
    return rrb.TimePanel(timeline=TIMELINE, play_state="following", state="collapsed")


def default_blueprint() -> rrb.Blueprint:
    """World view (about 2/3 of the width) beside the plots and the event log."""
    return rrb.Blueprint(
        rrb.Horizontal(
            world_view(),
            rrb.Vertical(progress_view(), plan_time_view(), nodes_view(), events_view(), row_shares=[3, 2, 2, 2]),
            column_shares=[2, 1],
        ),
        time_panel(),
        collapse_panels=True,
    )


def send_blueprint(recording, blueprint: rrb.Blueprint | None = None) -> None:
    """Send the (default) blueprint to a RecordingStream, as the active and default layout."""
    recording.send_blueprint(blueprint or default_blueprint(), make_active=True, make_default=True)


def save_blueprint(path, blueprint: rrb.Blueprint | None = None, app_id: str = APP_ID) -> None:
    """Write a .rbl file (a viewer loading it with a recording of ``app_id`` uses that layout)."""
    (blueprint or default_blueprint()).save(app_id, str(path))


def publish_blueprint(url: str, recording_id: str, app_id: str = APP_ID) -> None:
    """Send the default blueprint into the run's recording once, through the Rerun server at url."""
    import rerun as rr

    recording = rr.RecordingStream(app_id, recording_id=recording_id)
    recording.connect_grpc(url)
    send_blueprint(recording)
    recording.flush(timeout_sec=5.0)
    recording.disconnect()
