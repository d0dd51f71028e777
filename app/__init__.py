"""The application layer: the ``srs`` command line, which starts and inspects every part.

It sits above everything (common/, services/, experiments/, deploy/). `app.cli` gathers the command
modules of each part into one parser; those modules take their shared options from `app.options`,
which imports no command module.
"""
