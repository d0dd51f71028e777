"""Hypothesis strategies for hostile payloads of any message type, built from the contract's declarations.

Three kinds, all as bytes on the wire (what a subscriber gets from the bus):

* ``well_typed(cls, bases)``: a wire map of the right type whose every field has the declared type and
  fits the declared limits (so most of them decode), with hostile values: extreme, tiny, negative or
  (where declared) non-finite floats, 64-bit integers, strings up to their limit, arrays of any
  allowed shape (or the shape of a real sample, so per-cell arrays pass the grid's size check);
  half of them are a real message (``bases``) with one to three fields replaced so;
* ``garbage(cls, bases)``: random bytes, random msgpack, real payloads truncated or with flipped bytes,
  maps tagged as another type or schema version;
* ``payloads(cls, bases)``: either.

Sizes are capped (`CAP` items per variable dimension) so that a run stays fast: the limits themselves
are checked by tests/test_codec.py.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, Literal, get_args, get_origin

import msgpack
import numpy as np
from hypothesis import strategies as st

from common.contract import codec

CAP = 48  # items per variable dimension, characters per string (beyond: test_codec's job)
HOSTILE_FLOATS = (0.0, -0.0, 1e-300, -1e-300, 5e-324, 1e-9, 1.0, -1.0, 1e6, -1e6, 1e9, -1e9, 1e12, -1e12, 1e300,
                  -1e300, 1.7976931348623157e308, -1.7976931348623157e308)
HOSTILE_INTS = (0, 1, -1, 2, 255, 256, 2**31 - 1, -(2**31), 2**53, 2**63 - 1, -(2**63))


def _floats(nonfinite: bool) -> st.SearchStrategy:
    extremes = HOSTILE_FLOATS + ((float("nan"), float("inf"), float("-inf")) if nonfinite else ())
    return st.one_of(st.sampled_from(extremes), st.floats(allow_nan=nonfinite, allow_infinity=nonfinite))


def _text(longest: int) -> st.SearchStrategy:
    return st.one_of(st.text(max_size=min(longest, CAP)), st.sampled_from(["", "x" * longest, "\x00", "é" * min(longest, 8)]))


def _array(dtype: np.dtype, shape: tuple, max_shape: tuple, nonfinite: bool, like: Any) -> st.SearchStrategy:
    sizes = [st.just(s) if s is not None else st.integers(0, min(m, CAP)) for s, m in zip(shape, max_shape)]
    shapes = st.tuples(*sizes)
    if isinstance(like, np.ndarray) and like.dtype == dtype and like.ndim == len(shape):
        shapes = st.one_of(shapes, st.just(tuple(like.shape)))  # a real sample's shape: per-cell arrays fit their grid

    def fill(shp: tuple) -> st.SearchStrategy:
        count = int(np.prod(shp)) if shp else 1
        if dtype.kind == "f":
            values = st.one_of(st.sampled_from([0.0, 1.0, -1.0, 1e30, -1e30] + ([float("nan"), float("inf")] if nonfinite else [])),
                               st.lists(_floats(nonfinite), min_size=min(count, 8), max_size=min(count, 8)))
        elif dtype.kind == "b":
            values = st.booleans()
        else:
            info = np.iinfo(dtype)
            values = st.sampled_from(sorted({int(info.min), -1 if info.min < 0 else 0, 0, 1, int(info.max)}))

        def build(v) -> list:
            values = np.asarray(v, dtype=np.float64 if dtype.kind == "f" else dtype)
            if dtype.kind == "f" and not nonfinite:  # a float32 field's finite extremes, not an overflow to inf
                values = np.clip(values, np.finfo(dtype).min, np.finfo(dtype).max)
            with np.errstate(over="ignore", invalid="ignore"):
                flat = np.resize(values.astype(dtype), count) if count else np.zeros(0, dtype)
            return [dtype.str, list(shp), flat.tobytes()]

        return values.map(build)

    return shapes.flatmap(fill)


def field_value(hint: Any, meta: typing.Mapping[str, Any], like: Any = None) -> st.SearchStrategy:
    """A wire value of the field's declared type within its limits (hostile, see the module docstring)."""
    origin = get_origin(hint)
    bound: codec.Limits | None = meta.get("limits")
    if "array" in meta:
        dtype, shape = meta["array"]
        return _array(dtype, shape, bound.max_shape, meta.get("nonfinite", False), like)
    if hint is float:
        return _floats(meta.get("nonfinite", False))
    if hint is int:
        return st.one_of(st.sampled_from(HOSTILE_INTS), st.integers(-(2**63), 2**63 - 1))
    if hint is bool:
        return st.booleans()
    if hint is str and "one_of" in meta:
        names = st.sampled_from(sorted(meta["one_of"]()))
        return st.one_of(names, names, names, _text(bound.max_len))  # mostly registered: they reach the core
    if hint is str:
        return _text(bound.max_len) if like is None else st.one_of(st.just(like), _text(bound.max_len))
    if origin is Literal:
        return st.sampled_from(get_args(hint))
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        inner = [a for a in get_args(hint) if a is not type(None)][0]
        return st.one_of(st.none(), field_value(inner, meta, like))
    if origin is list:
        (item,) = get_args(hint)
        samples = like if isinstance(like, list) and like else [None]
        return st.lists(field_value(item, {}, samples[0]), max_size=min(bound.max_len, 6))
    if origin is dict:
        _, value_hint = get_args(hint)
        value_meta = {"limits": codec.Limits(max_len=bound.item_len)} if bound.item_len is not None else {}
        return st.dictionaries(_text(bound.key_len), field_value(value_hint, value_meta), max_size=min(bound.max_len, 4))
    if origin is tuple:
        return st.tuples(*[field_value(h, {}) for h in get_args(hint)]).map(list)
    if dataclasses.is_dataclass(hint):
        return well_typed_map(hint, [like] if like is not None and type(like) is hint else [])
    raise TypeError(f"no strategy for {hint!r}")


def _fields(cls: type) -> list[tuple[str, Any, typing.Mapping[str, Any]]]:
    hints = typing.get_type_hints(cls)
    return [(f.name, hints[f.name], f.metadata) for f in dataclasses.fields(cls)]


def well_typed_map(cls: type, bases: list) -> st.SearchStrategy:
    """A wire map (dict) of type cls: every field generated, or a base with one to three fields replaced."""
    fields = _fields(cls)
    header = {codec.SCHEMA_KEY: cls.__name__, codec.VERSION_KEY: cls.SCHEMA_VERSION}
    like = bases[0] if bases else None
    fresh = st.fixed_dictionaries({name: field_value(hint, meta, getattr(like, name, None)) for name, hint, meta in fields})
    strategies = [fresh.map(lambda d: {**header, **d})]
    if bases:
        @st.composite
        def mutated(draw) -> dict:
            base = draw(st.sampled_from(bases))
            wire = codec._to_wire(base)
            chosen = draw(st.lists(st.sampled_from(fields), min_size=1, max_size=3, unique_by=lambda f: f[0]))
            for name, hint, meta in chosen:
                wire[name] = draw(field_value(hint, meta, getattr(base, name)))
            return wire

        strategies.append(mutated())
    return st.one_of(*strategies)


def well_typed(cls: type, bases: list) -> st.SearchStrategy:
    return well_typed_map(cls, bases).map(lambda wire: msgpack.packb(wire, use_bin_type=True))


_JUNK = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-(2**63), 2**64 - 1), st.floats(), st.text(max_size=20),
                               st.binary(max_size=20)),
                     lambda inner: st.one_of(st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=8), inner, max_size=5)),
                     max_leaves=20)


def garbage(cls: type, bases: list) -> st.SearchStrategy:
    """Bytes that are mostly not a valid cls: random, random msgpack, damaged real payloads, wrong tags."""
    real = [codec.encode(b) for b in bases] or [msgpack.packb({codec.SCHEMA_KEY: cls.__name__})]
    header = {codec.SCHEMA_KEY: cls.__name__, codec.VERSION_KEY: cls.SCHEMA_VERSION}

    @st.composite
    def damaged(draw) -> bytes:
        data = bytearray(draw(st.sampled_from(real)))
        if draw(st.booleans()) and data:
            return bytes(data[:draw(st.integers(0, len(data) - 1))])
        for _ in range(draw(st.integers(1, 4))):
            if data:
                data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
        return bytes(data)

    tagged = st.dictionaries(st.text(max_size=12), _JUNK, max_size=6).map(lambda d: {**d, **header})
    wrong = st.fixed_dictionaries({codec.SCHEMA_KEY: st.sampled_from(sorted(codec.MESSAGE_TYPES)),
                                   codec.VERSION_KEY: st.sampled_from([0, 2, -1, "1", None])})
    return st.one_of(st.binary(max_size=200), _JUNK.map(lambda v: msgpack.packb(v, use_bin_type=True)), damaged(),
                     tagged.map(lambda d: msgpack.packb(d, use_bin_type=True)),
                     wrong.map(lambda d: msgpack.packb(d, use_bin_type=True)))


def payloads(cls: type, bases: list) -> st.SearchStrategy:
    return st.one_of(well_typed(cls, bases), garbage(cls, bases))
