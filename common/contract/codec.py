"""The wire codec: message dataclasses <-> msgpack bytes, with validation on decode.

Every message in `common.contract.messages` is a dataclass registered here with `@message(version)`.
A message travels as a msgpack map ``{"_t": type name, "_v": schema version, field: value, ...}``;
numpy arrays travel as ``[dtype, shape, raw bytes]`` (no per-element conversion: ~1 µs for a
1081-beam scan instead of ~30 µs for ``tolist()``).

Decoding validates everything a sender could get wrong and raises one error type,
`DecodeError`, whose message names the message type and the field::

    data = encode(LaserScan(...))
    scan = decode(data, LaserScan)        # DecodeError if data is not a valid LaserScan

Field rules, derived from the dataclass annotations once per class:
- ``float``: int or float, finite unless the field is declared ``nonfinite()``;
- ``int``, ``bool``: exactly that type (bool is not an int here);
- ``str``: declared ``text(max_len)``; ``one_of(names)``: one of the values a registry holds at
  decode time (instruction kinds); ``Literal[...]``: one of the listed values (enums);
- ``np.ndarray``: declared with ``array(dtype, shape, max_shape=...)``, shape entries ``None`` = any
  length up to ``max_shape``; float arrays must be finite unless declared ``nonfinite=True``;
- nested message dataclasses, ``list[Message]`` declared ``items(max_len)``, ``dict[str, float]``,
  ``dict[str, str]``, ``dict[str, list[float]]`` declared ``entries(max_len, key_len, item_len)``,
  ``X | None``.

Every message is hostile until decoded and bounded: a str, list, dict or variable-length array
field without a declared limit is an error when its class is first used (`TypeError`), so no
field is ever unbounded. A payload longer than the most its class can hold is refused before it
is unpacked. `limits(cls)` returns each field's `Limits` (a fuzzer builds its payloads from them)
and `max_payload(cls)` the largest valid payload, in bytes.
Arrays decoded from bytes are read-only views (np.frombuffer); copy before writing.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any, Callable, Literal, get_args, get_origin

import msgpack
import numpy as np

SCHEMA_KEY = "_t"
VERSION_KEY = "_v"

# Registry of message classes by wire name, filled by @message.
MESSAGE_TYPES: dict[str, type] = {}


class DecodeError(ValueError):
    """A payload is not a valid message: the text names the message type and the field."""


@dataclasses.dataclass(frozen=True)
class Limits:
    """How big one field may be, as declared next to it in `common.contract.messages`."""

    max_len: int | None = None  # str: characters; list: items; dict: entries
    max_shape: tuple[int, ...] | None = None  # ndarray: the largest size of each dimension
    key_len: int | None = None  # dict: characters of a key
    item_len: int | None = None  # dict: characters of a str value, items of a list value


_MISSING = dataclasses.MISSING


def text(max_len: int, default: Any = _MISSING) -> Any:
    """Declare a str field of at most ``max_len`` characters."""
    return dataclasses.field(default=default, metadata={"limits": Limits(max_len=max_len)})


def items(max_len: int) -> Any:
    """Declare a required list field of at most ``max_len`` items."""
    return dataclasses.field(metadata={"limits": Limits(max_len=max_len)})


def entries(max_len: int, key_len: int, item_len: int | None = None) -> Any:
    """Declare a dict field (default empty) of at most ``max_len`` entries, keys of at most ``key_len``
    characters and, for str or list values, values of at most ``item_len`` characters or items."""
    return dataclasses.field(default_factory=dict,
                             metadata={"limits": Limits(max_len=max_len, key_len=key_len, item_len=item_len)})


def array(dtype: str, shape: tuple[int | None, ...], *, max_shape: tuple[int, ...] | None = None,
          nonfinite: bool = False, default: Any = None) -> Any:
    """Declare an ndarray field with its dtype and shape (None = any length up to that entry of max_shape)."""
    if None in shape:
        if max_shape is None or len(max_shape) != len(shape):
            raise TypeError(f"codec: an array of shape {shape} needs max_shape with one size per dimension")
        max_shape = tuple(int(m if s is None else s) for s, m in zip(shape, max_shape))
    else:
        max_shape = tuple(shape)
    meta = {"array": (np.dtype(dtype), tuple(shape)), "nonfinite": nonfinite, "limits": Limits(max_shape=max_shape)}
    if default is None:
        empty_shape = tuple(0 if s is None else s for s in shape)
        return dataclasses.field(default_factory=lambda: np.zeros(empty_shape, dtype=dtype), metadata=meta)
    return dataclasses.field(default_factory=default, metadata=meta)


def nonfinite(default: float = math.nan) -> Any:
    """Declare a float field that may hold inf/NaN (e.g. 'never' timestamps)."""
    return dataclasses.field(default=default, metadata={"nonfinite": True})


def one_of(names: Callable[[], Any], max_len: int) -> Any:
    """Declare a required str field (at most ``max_len`` characters) whose allowed values are ``names()``
    at decode time (a registry that grows)."""
    return dataclasses.field(metadata={"one_of": names, "limits": Limits(max_len=max_len)})


def message(version: int) -> Callable[[type], type]:
    """Class decorator: make a dataclass a wire message with a schema version."""

    def wrap(cls: type) -> type:
        cls = dataclasses.dataclass(cls)
        cls.SCHEMA_VERSION = version
        MESSAGE_TYPES[cls.__name__] = cls
        return cls

    return wrap


def encode(msg: Any) -> bytes:
    """Serialise a message dataclass to msgpack bytes."""
    return msgpack.packb(_to_wire(msg), use_bin_type=True)


def decode(data: bytes | bytearray | memoryview, cls: type) -> Any:
    """Parse and validate bytes as a message of type ``cls``; raise DecodeError on any problem."""
    schema = _SCHEMAS.get(cls) or _schema(cls)
    if len(data) > schema.max_payload:
        raise DecodeError(f"{cls.__name__}: payload of {len(data)} bytes, at most {schema.max_payload} for this type")
    try:
        raw = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types for garbage
        raise DecodeError(f"{cls.__name__}: payload is not msgpack ({type(exc).__name__}: {_show(str(exc))})") from None
    return _top_level(raw, cls, schema)


def from_wire(raw: Any, cls: type) -> Any:
    """Validate an already-unpacked wire value as message ``cls``."""
    return _top_level(raw, cls, _schema(cls))


def _top_level(raw: Any, cls: type, schema: "_Schema") -> Any:
    if not isinstance(raw, dict):
        raise DecodeError(f"{cls.__name__}: expected a map, got {type(raw).__name__}")
    tag = raw.get(SCHEMA_KEY)
    if tag != cls.__name__:
        raise DecodeError(f"{cls.__name__}: payload is a {_show(tag)} message")
    version = raw.get(VERSION_KEY)
    if version != cls.SCHEMA_VERSION:
        raise DecodeError(f"{cls.__name__}: schema version {_show(version)}, this build reads {cls.SCHEMA_VERSION}")
    return schema.build(raw, cls.__name__)


def limits(cls: type) -> dict[str, Limits]:
    """The declared limits of each bounded field of message ``cls`` (nested messages: see their own class)."""
    return dict(_schema(cls).limits)


def max_payload(cls: type) -> int:
    """The largest payload a valid ``cls`` can take, in bytes (longer ones are refused unread)."""
    return _schema(cls).max_payload


def _show(value: Any) -> str:
    """A value for an error message: a hostile megabyte string must not become a megabyte log line."""
    text_ = repr(value)
    return text_ if len(text_) <= 60 else f"{text_[:40]}... ({len(text_)} characters)"


# --- encoding -------------------------------------------------------------------------------

def _to_wire(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        arr = np.ascontiguousarray(value)
        return [arr.dtype.str, list(arr.shape), arr.tobytes()]
    if hasattr(value, "__dataclass_fields__"):
        return _schema(type(value)).to_wire(value)
    if isinstance(value, (list, tuple)):
        return [_to_wire(v) for v in value]
    if isinstance(value, dict):
        return {k: _to_wire(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    return value


# --- per-class schema, compiled once -----------------------------------------------------------

Checker = Callable[[Any, str], Any]


class _Schema:
    def __init__(self, cls: type):
        hints = typing.get_type_hints(cls)
        self.fields: list[tuple[str, Checker, bool]] = []
        # Per-field encoders: None for plain scalars/strings (sent as they are), which keeps
        # encoding a scan at a few microseconds.
        self.encoders: list[tuple[str, Callable[[Any], Any] | None]] = []
        self.limits: dict[str, Limits] = {}
        # The longest valid payload: the map header, then each field's name and largest value.
        self.max_payload = 5 + 2 * (5 + 2) + 5 + 4 * len(cls.__name__) + 9
        for f in dataclasses.fields(cls):
            has_default = f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
            try:
                check = _checker(hints[f.name], f.metadata)
                self.max_payload += 5 + 4 * len(f.name) + _max_bytes(hints[f.name], f.metadata)
            except _Unbounded as exc:
                raise TypeError(f"codec: {cls.__name__}.{f.name}: {exc}; declare its limit in common.contract.messages") from None
            self.fields.append((f.name, check, has_default))
            if "limits" in f.metadata:
                self.limits[f.name] = f.metadata["limits"]
            scalar = hints[f.name] in (float, int, bool, str) or get_origin(hints[f.name]) is Literal
            self.encoders.append((f.name, None if scalar and "array" not in f.metadata else _to_wire))
        self.cls = cls
        self.header = {SCHEMA_KEY: cls.__name__, VERSION_KEY: cls.SCHEMA_VERSION}
        self._fast_build = self._compile_fast_build(hints)

    def _compile_fast_build(self, hints: dict) -> Callable[[dict], Any]:
        """Generate a decoder for a top-level message with every field present.

        Finite floats (the common case) are checked inline; anything else goes through the
        field's checker, which also produces the error message. Generating the code once per
        class keeps decoding a scan within its microsecond budget.
        """
        lines = ["def fast_build(raw, where):", "    obj = new(cls)", "    d = obj.__dict__"]
        env: dict[str, Any] = {"new": object.__new__, "cls": self.cls}
        for i, (name, check, _) in enumerate(self.fields):
            env[f"c{i}"] = check
            lines.append(f"    v = raw[{name!r}]")
            if hints[name] is float and check is _float_finite:
                lines.append(f"    d[{name!r}] = v if type(v) is float and v - v == 0.0 else c{i}(v, where + {'.' + name!r})")
            else:
                lines.append(f"    d[{name!r}] = c{i}(v, where + {'.' + name!r})")
        lines.append("    return obj")
        exec("\n".join(lines), env)
        return env["fast_build"]

    def to_wire(self, msg: Any) -> dict:
        out = dict(self.header)
        values = msg.__dict__
        for name, enc in self.encoders:
            out[name] = values[name] if enc is None else enc(values[name])
        return out

    def build(self, raw: dict, where: str) -> Any:
        if len(raw) == len(self.fields) + 2:
            try:
                return self._fast_build(raw, where)
            except KeyError:
                pass  # a field is missing (another one is extra): the slow path names it
        kwargs = {}
        complete = True
        for name, check, has_default in self.fields:
            if name in raw:
                kwargs[name] = check(raw[name], f"{where}.{name}")
            elif not has_default:
                raise DecodeError(f"{where}.{name}: missing")
            else:
                complete = False
        if complete:
            # Every field was on the wire and validated: fill the instance directly, which is
            # several times faster than the generated __init__ (+ __post_init__ defaults).
            obj = object.__new__(self.cls)
            obj.__dict__.update(kwargs)
            return obj
        return self.cls(**kwargs)


_SCHEMAS: dict[type, _Schema] = {}


def _schema(cls: type) -> _Schema:
    schema = _SCHEMAS.get(cls)
    if schema is None:
        schema = _SCHEMAS[cls] = _Schema(cls)
    return schema


class _Unbounded(TypeError):
    """A field of variable size without a declared limit (turned into a TypeError naming the field)."""


def _limits(meta: typing.Mapping[str, Any], what: str) -> Limits:
    found = meta.get("limits")
    if found is None or (found.max_len is None and found.max_shape is None):
        raise _Unbounded(f"a {what} field has no size limit")
    return found


def _checker(hint: Any, meta: typing.Mapping[str, Any]) -> Checker:
    origin = get_origin(hint)
    if "array" in meta:
        return _array_checker(*meta["array"], _limits(meta, "array").max_shape, nonfinite=meta.get("nonfinite", False))
    if hint is float:
        return _float_any if meta.get("nonfinite") else _float_finite
    if hint is int:
        return _exact(int)
    if hint is bool:
        return _exact(bool)
    if hint is str and "one_of" in meta:
        names, longest = meta["one_of"], _limits(meta, "str").max_len

        def check_registered(v: Any, where: str) -> str:
            if type(v) is not str or len(v) > longest or v not in names():
                raise DecodeError(f"{where}: {_show(v)} is not one of {', '.join(map(repr, names()))}")
            return v

        return check_registered
    if hint is str:
        return _text_checker(_limits(meta, "str").max_len)
    if origin is Literal:
        allowed = get_args(hint)

        def check_enum(v: Any, where: str) -> Any:
            if isinstance(v, bool) or not isinstance(v, (str, int)) or v not in allowed:
                raise DecodeError(f"{where}: {_show(v)} is not one of {', '.join(map(repr, allowed))}")
            return v

        return check_enum
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [a for a in get_args(hint) if a is not type(None)]
        inner = _checker(args[0], meta)

        def check_optional(v: Any, where: str) -> Any:
            return None if v is None else inner(v, where)

        return check_optional
    if origin is list:
        (item_hint,) = get_args(hint)
        longest = _limits(meta, "list").max_len
        item = _checker(item_hint, {})

        def check_list(v: Any, where: str) -> list:
            if not isinstance(v, list):
                raise DecodeError(f"{where}: expected a list, got {type(v).__name__}")
            if len(v) > longest:
                raise DecodeError(f"{where}: {len(v)} items, at most {longest}")
            return [item(x, f"{where}[{i}]") for i, x in enumerate(v)]

        return check_list
    if origin is dict:
        key_hint, value_hint = get_args(hint)
        bound = _limits(meta, "dict")
        if bound.key_len is None:
            raise _Unbounded("a dict field has no key length limit")
        key_check = _checker(key_hint, {"limits": Limits(max_len=bound.key_len)})
        value_meta = {"limits": Limits(max_len=bound.item_len)} if bound.item_len is not None else {}
        value_check = _checker(value_hint, value_meta)

        def check_dict(v: Any, where: str) -> dict:
            if not isinstance(v, dict):
                raise DecodeError(f"{where}: expected a map, got {type(v).__name__}")
            if len(v) > bound.max_len:
                raise DecodeError(f"{where}: {len(v)} entries, at most {bound.max_len}")
            return {key_check(k, f"{where} key"): value_check(x, f"{where}[{_show(k)}]") for k, x in v.items()}

        return check_dict
    if origin is tuple:
        items_ = [_checker(h, {}) for h in get_args(hint)]

        def check_tuple(v: Any, where: str) -> tuple:
            if not isinstance(v, list) or len(v) != len(items_):
                raise DecodeError(f"{where}: expected {len(items_)} values")
            return tuple(c(x, f"{where}[{i}]") for i, (c, x) in enumerate(zip(items_, v)))

        return check_tuple
    if dataclasses.is_dataclass(hint):

        def check_nested(v: Any, where: str) -> Any:
            if not isinstance(v, dict):
                raise DecodeError(f"{where}: expected a {hint.__name__} map, got {type(v).__name__}")
            if v.get(SCHEMA_KEY) != hint.__name__:
                raise DecodeError(f"{where}: expected a {hint.__name__}, got {_show(v.get(SCHEMA_KEY))}")
            return _schema(hint).build(v, where)

        return check_nested
    raise TypeError(f"codec: unsupported field type {hint!r}")


def _max_bytes(hint: Any, meta: typing.Mapping[str, Any]) -> int:
    """The most bytes a valid value of this field takes in msgpack (an over-estimate: 4 bytes a character)."""
    origin = get_origin(hint)
    bound: Limits | None = meta.get("limits")
    if "array" in meta:
        dtype, _ = meta["array"]
        return 5 + (5 + 8) + (5 + 9 * len(bound.max_shape)) + 5 + math.prod(bound.max_shape) * dtype.itemsize
    if hint in (float, int, bool):
        return 9
    if hint is str:
        return 5 + 4 * bound.max_len
    if origin is Literal:
        return max(5 + 4 * len(a) if isinstance(a, str) else 9 for a in get_args(hint))
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return max(1, _max_bytes([a for a in get_args(hint) if a is not type(None)][0], meta))
    if origin is list:
        (item_hint,) = get_args(hint)
        return 5 + bound.max_len * _max_bytes(item_hint, {})
    if origin is dict:
        _, value_hint = get_args(hint)
        value_meta = {"limits": Limits(max_len=bound.item_len)} if bound.item_len is not None else {}
        return 5 + bound.max_len * (5 + 4 * bound.key_len + _max_bytes(value_hint, value_meta))
    if origin is tuple:
        return 5 + sum(_max_bytes(h, {}) for h in get_args(hint))
    if dataclasses.is_dataclass(hint):
        return _schema(hint).max_payload
    raise TypeError(f"codec: unsupported field type {hint!r}")


def _text_checker(longest: int) -> Checker:
    def check(v: Any, where: str) -> str:
        if type(v) is not str:
            raise DecodeError(f"{where}: expected str, got {type(v).__name__}")
        if len(v) > longest:
            raise DecodeError(f"{where}: {len(v)} characters, at most {longest}")
        return v

    return check


def _exact(kind: type) -> Checker:
    def check(v: Any, where: str) -> Any:
        if type(v) is not kind:
            raise DecodeError(f"{where}: expected {kind.__name__}, got {type(v).__name__}")
        return v

    return check


def _float_any(v: Any, where: str) -> float:
    if type(v) is float:
        return v
    if type(v) is int:
        return float(v)
    raise DecodeError(f"{where}: expected a number, got {type(v).__name__}")


def _float_finite(v: Any, where: str) -> float:
    if type(v) is float:
        if v - v != 0.0:  # inf - inf and nan - nan are nan: the fastest finiteness test
            raise DecodeError(f"{where}: {v} is not a finite number")
        return v
    if type(v) is int:
        return float(v)
    raise DecodeError(f"{where}: expected a number, got {type(v).__name__}")


def _array_checker(dtype: np.dtype, shape: tuple[int | None, ...], max_shape: tuple[int, ...], *,
                   nonfinite: bool) -> Checker:
    check_finite = dtype.kind == "f" and not nonfinite
    ndim = len(shape)
    dtype_str, itemsize = dtype.str, dtype.itemsize
    wanted = "(" + ", ".join(f"<={m}" if s is None else str(s) for s, m in zip(shape, max_shape)) + ("," if ndim == 1 else "") + ")"

    def check(v: Any, where: str) -> np.ndarray:
        if type(v) is not list or len(v) != 3:
            raise DecodeError(f"{where}: expected an array [dtype, shape, bytes]")
        dt, shp, buf = v
        if dt != dtype_str:
            raise DecodeError(f"{where}: dtype {_show(dt)}, expected {dtype_str!r}")
        if type(shp) is not list or len(shp) != ndim or not all(type(s) is int and s >= 0 for s in shp):
            raise DecodeError(f"{where}: shape {_show(shp)}, expected {ndim} non-negative sizes")
        for got, want, most in zip(shp, shape, max_shape):
            if got > most or (want is not None and got != want):
                raise DecodeError(f"{where}: shape {tuple(shp)}, expected {wanted}")
        if type(buf) is not bytes:
            raise DecodeError(f"{where}: array data is not bytes")
        count = shp[0] if ndim == 1 else math.prod(shp)
        if len(buf) != count * itemsize:
            raise DecodeError(f"{where}: {len(buf)} bytes for shape {tuple(shp)} of {dtype_str}")
        arr = np.frombuffer(buf, dtype=dtype)
        if ndim != 1:
            arr = arr.reshape(shp)
        if check_finite and count and not np.isfinite(arr).all():
            raise DecodeError(f"{where}: contains non-finite values")
        return arr

    return check
