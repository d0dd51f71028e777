"""The vector worlds the project ships (TOML, format in ``common.maps``); load them by name.

    from common.maps import builtin_worlds, load_map
    builtin_worlds()          # -> ['campus', 'courtyard', 'plaza']
    grid = load_map("plaza")
"""
