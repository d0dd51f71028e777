"""The error every map and world loader raises (`common.world.maps`, `vector_world`, `clutter`, `world`)."""


class MapError(ValueError):
    """A map file or map value is unusable; the message names the file and the problem."""
