"""The simulator service: the world, the robot and its laser, the people, episodes and the truth.

`core.SimCore` (pure) holds it all; `node` runs it on the bus as the run's clock; `cli` adds
``srs sim`` and ``srs sim scan``. See docs/sim.md.
"""
