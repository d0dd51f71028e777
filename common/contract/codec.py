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
- ``int``, ``bool``, ``str``: exactly that type (bool is not an int here);
- ``Literal[...]``: one of the listed values (enums); ``str`` declared ``one_of(names)``: one of the
  values a registry holds at decode time (instruction kinds);
- ``np.ndarray``: declared with ``array(dtype, shape)``, shape entries ``None`` = any length;
  float arrays must be finite unless declared ``nonfinite=True``;
- nested message dataclasses, ``list[Message]``, ``dict[str, float]``, ``dict[str, str]``,
  ``X | None``.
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


def array(dtype: str, shape: tuple[int | None, ...], *, nonfinite: bool = False, default: Any = None) -> Any:
    """Declare an ndarray field with its dtype and shape (None = any length)."""
    meta = {"array": (np.dtype(dtype), tuple(shape)), "nonfinite": nonfinite}
    if default is None:
        empty_shape = tuple(0 if s is None else s for s in shape)
        return dataclasses.field(default_factory=lambda: np.zeros(empty_shape, dtype=dtype), metadata=meta)
    return dataclasses.field(default_factory=default, metadata=meta)


def nonfinite(default: float = math.nan) -> Any:
    """Declare a float field that may hold inf/NaN (e.g. 'never' timestamps)."""
    return dataclasses.field(default=default, metadata={"nonfinite": True})


def one_of(names: Callable[[], Any]) -> Any:
    """Declare a required str field whose allowed values are ``names()`` at decode time (a registry that grows)."""
    return dataclasses.field(metadata={"one_of": names})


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
    try:
        raw = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types for garbage
        raise DecodeError(f"{cls.__name__}: payload is not msgpack ({type(exc).__name__}: {exc})") from None
    return from_wire(raw, cls)


def from_wire(raw: Any, cls: type) -> Any:
    """Validate an already-unpacked wire value as message ``cls``."""
    if not isinstance(raw, dict):
        raise DecodeError(f"{cls.__name__}: expected a map, got {type(raw).__name__}")
    tag = raw.get(SCHEMA_KEY)
    if tag != cls.__name__:
        raise DecodeError(f"{cls.__name__}: payload is a {tag!r} message")
    version = raw.get(VERSION_KEY)
    if version != cls.SCHEMA_VERSION:
        raise DecodeError(f"{cls.__name__}: schema version {version!r}, this build reads {cls.SCHEMA_VERSION}")
    return _schema(cls).build(raw, cls.__name__)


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
        for f in dataclasses.fields(cls):
            has_default = f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
            self.fields.append((f.name, _checker(hints[f.name], f.metadata), has_default))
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


def _checker(hint: Any, meta: typing.Mapping[str, Any]) -> Checker:
    origin = get_origin(hint)
    if "array" in meta:
        return _array_checker(*meta["array"], nonfinite=meta.get("nonfinite", False))
    if hint is float:
        return _float_any if meta.get("nonfinite") else _float_finite
    if hint is int:
        return _exact(int)
    if hint is bool:
        return _exact(bool)
    if hint is str and "one_of" in meta:
        names = meta["one_of"]

        def check_registered(v: Any, where: str) -> str:
            if type(v) is not str or v not in names():
                raise DecodeError(f"{where}: {v!r} is not one of {', '.join(map(repr, names()))}")
            return v

        return check_registered
    if hint is str:
        return _exact(str)
    if origin is Literal:
        allowed = get_args(hint)

        def check_enum(v: Any, where: str) -> Any:
            if isinstance(v, bool) or v not in allowed:
                raise DecodeError(f"{where}: {v!r} is not one of {', '.join(map(repr, allowed))}")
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
        item = _checker(item_hint, {})

        def check_list(v: Any, where: str) -> list:
            if not isinstance(v, list):
                raise DecodeError(f"{where}: expected a list, got {type(v).__name__}")
            return [item(x, f"{where}[{i}]") for i, x in enumerate(v)]

        return check_list
    if origin is dict:
        key_hint, value_hint = get_args(hint)
        key_check, value_check = _checker(key_hint, {}), _checker(value_hint, {})

        def check_dict(v: Any, where: str) -> dict:
            if not isinstance(v, dict):
                raise DecodeError(f"{where}: expected a map, got {type(v).__name__}")
            return {key_check(k, f"{where} key"): value_check(x, f"{where}[{k!r}]") for k, x in v.items()}

        return check_dict
    if origin is tuple:
        items = [_checker(h, {}) for h in get_args(hint)]

        def check_tuple(v: Any, where: str) -> tuple:
            if not isinstance(v, list) or len(v) != len(items):
                raise DecodeError(f"{where}: expected {len(items)} values")
            return tuple(c(x, f"{where}[{i}]") for i, (c, x) in enumerate(zip(items, v)))

        return check_tuple
    if dataclasses.is_dataclass(hint):

        def check_nested(v: Any, where: str) -> Any:
            if not isinstance(v, dict):
                raise DecodeError(f"{where}: expected a {hint.__name__} map, got {type(v).__name__}")
            if v.get(SCHEMA_KEY) != hint.__name__:
                raise DecodeError(f"{where}: expected a {hint.__name__}, got {v.get(SCHEMA_KEY)!r}")
            return _schema(hint).build(v, where)

        return check_nested
    raise TypeError(f"codec: unsupported field type {hint!r}")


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


def _array_checker(dtype: np.dtype, shape: tuple[int | None, ...], *, nonfinite: bool) -> Checker:
    check_finite = dtype.kind == "f" and not nonfinite
    ndim = len(shape)
    dtype_str, itemsize = dtype.str, dtype.itemsize

    def check(v: Any, where: str) -> np.ndarray:
        if type(v) is not list or len(v) != 3:
            raise DecodeError(f"{where}: expected an array [dtype, shape, bytes]")
        dt, shp, buf = v
        if dt != dtype_str:
            raise DecodeError(f"{where}: dtype {dt!r}, expected {dtype_str!r}")
        if type(shp) is not list or len(shp) != ndim or not all(type(s) is int and s >= 0 for s in shp):
            raise DecodeError(f"{where}: shape {shp!r}, expected {ndim} non-negative sizes")
        for got, want in zip(shp, shape):
            if want is not None and got != want:
                raise DecodeError(f"{where}: shape {tuple(shp)}, expected {shape}")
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
