"""The application layer: the ``srs`` command line, which starts and inspects every part.

It sits above everything (common/, services/, experiments/, deploy/); nothing imports it but tests.
"""
