"""The world both agents search: occupancy maps (map_server and vector worlds), clutter, the shared search grid.

Built on `common.contract`; no bus, no visualisation.
"""
