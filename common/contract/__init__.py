"""The contract every part agrees on: messages and their codec, key expressions, parameters, the clock.

Nothing here imports Zenoh, Rerun or any other layer of ``common/``; every other layer builds on it.
"""
