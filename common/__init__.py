"""What every service shares, in layers that only depend downwards:

- `common.contract` — messages and codec, key expressions, parameters, the clock, instruction kinds;
- `common.world` — maps and the search grid;
- `common.runtime` — the one shape of a service core, the local runner and the node loop;
- `common.transport` — the Zenoh bus;
- `common.viz` — Rerun visualisation.

Nothing in ``common/`` imports ``services/``, ``experiments/``, ``deploy/`` or ``app/``.
"""
