"""The world layer's one error type."""


class MapError(ValueError):
    """A map file or map value is unusable; the message names the file and the problem."""
