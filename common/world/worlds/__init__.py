"""The vector worlds the project ships (TOML, format in ``common.world.maps``); load them by name.

    from common.world.maps import builtin_worlds, load_map
    builtin_worlds()          # -> ['campus', 'courtyard', 'plaza']
    grid = load_map("plaza")
"""
