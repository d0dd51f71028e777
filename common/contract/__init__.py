"""The contract every part agrees on: messages and their codec, key expressions, parameters, the clock,
and the instruction kinds (`instructions`: what each means to every part; `instruction_book`: the
bookkeeping of the consumers that act on them).

Nothing here imports Zenoh, Rerun or any other layer of ``common/``; every other layer builds on it.
"""
