"""Visualisation in Rerun: every service logs what it publishes into one recording of the run.

The modules, each depending only on those listed before it (docs/visualisation.md):

- `params` — the [viz] configuration section;
- `frame` — where things are drawn: the map frame in Rerun's 2D view, the entity tree, the timeline;
- `style` — how they look: colours, per-cell layer classes, draw order, line widths;
- `handlers` — one handler per bus message type, registered by the message class's name;
- `blueprint` — the default layout of the viewer, and sending it into a recording;
- `server` — the run's Rerun server and viewer processes, saving and verifying .rrd files;
- `logger` — `VizLogger`, the per-process connection: batching, rate limits, the handlers' dispatch;
- `recorder` — one recording file per episode, fed from the bus.
"""


class VizError(RuntimeError):
    """The Rerun server or viewer could not be started, a recording could not be finalised, or a message
    cannot be drawn (reported by the logger, never raised into a service)."""
