"""Self-describing parameters and TOML configuration (DESIGN.md §4, OMPL-style parameters).

Each service declares its parameters once, with default, unit, allowed range or choices and a
one-line description; configuration comes from those defaults, then a TOML file, then
``--set section.key=value`` overrides. A bad key or value is a `ConfigError` naming the key and
what is allowed::

    SIM = declare("sim", [
        Param("robot_max_v", 0.7, "m/s", (0.0, 2.0), "robot top speed (the paper's limit)"),
        Param("laser_beams", 1081, "", (2, 10000), "number of laser beams"),
    ])
    cfg = load_config(path=None, overrides=["sim.robot_max_v=0.5"])
    cfg["sim"]["robot_max_v"]      # 0.5

``srs config --show`` prints the effective configuration as TOML with each parameter's unit,
range and description as comments.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable


class ConfigError(ValueError):
    """A configuration file, key or value is wrong; the text names the key and what is allowed."""


@dataclass(frozen=True)
class Param:
    name: str
    default: Any
    unit: str = ""
    allowed: tuple | None = None  # (lo, hi) for numbers (inclusive), or a tuple of choices for str
    description: str = ""
    # Run on every value given (not on the default) after the type and range checks; a ValueError it
    # raises becomes a ConfigError naming the key. [instructions] kinds imports its modules here.
    validate: Callable[[Any], None] | None = field(default=None, compare=False)

    @property
    def kind(self) -> type:
        return type(self.default)

    def allowed_text(self) -> str:
        if self.kind is bool:
            return "true or false"
        if isinstance(self.default, str):
            return "one of " + ", ".join(map(repr, self.allowed)) if self.allowed else "a string"
        if isinstance(self.default, list):
            return "a list"
        if self.allowed:
            lo, hi = self.allowed
            return f"a {'whole ' if self.kind is int else ''}number in [{lo}, {hi}]"
        return f"a {self.kind.__name__}"

    def check(self, value: Any, where: str) -> Any:
        """Validate a value for this parameter (ints are accepted for floats)."""
        value = self._check_type(value, where)
        if self.validate is not None:
            try:
                self.validate(value)
            except ValueError as exc:
                raise ConfigError(f"{where}: {exc}") from None
        return value

    def _check_type(self, value: Any, where: str) -> Any:
        bad = ConfigError(f"{where}: {value!r} is not allowed; expected {self.allowed_text()}")
        if self.kind is bool:
            if type(value) is not bool:
                raise bad
            return value
        if self.kind is float:
            if type(value) not in (int, float) or not math.isfinite(value):
                raise bad
            value = float(value)
        elif self.kind is int:
            if type(value) is not int:
                raise bad
        elif isinstance(self.default, list):
            if not isinstance(value, list):
                raise bad
            return value
        elif not isinstance(value, self.kind):
            raise bad
        if self.allowed:
            if isinstance(self.default, str):
                if value not in self.allowed:
                    raise bad
            else:
                lo, hi = self.allowed
                if not lo <= value <= hi:
                    raise bad
        return value


@dataclass
class Section:
    name: str
    params: dict[str, Param] = field(default_factory=dict)

    def defaults(self) -> dict[str, Any]:
        return {p.name: p.default for p in self.params.values()}


# Every declared section, by name; filled by declare() at import of each service's params module.
REGISTRY: dict[str, Section] = {}


def declare(section: str, params: list[Param]) -> Section:
    """Declare a section's parameters (once per section)."""
    if section in REGISTRY:
        raise ConfigError(f"section [{section}] declared twice")
    sec = Section(section, {p.name: p for p in params})
    for p in params:
        p._check_type(p.default, f"{section}.{p.name} (default)")
    REGISTRY[section] = sec
    return sec


def defaults(section: str) -> dict[str, Any]:
    return REGISTRY[section].defaults()


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = (), *, sections=None) -> dict[str, dict[str, Any]]:
    """Effective config: declared defaults, then the TOML file, then ``section.key=value`` overrides."""
    names = sections if sections is not None else list(REGISTRY)
    cfg = {name: REGISTRY[name].defaults() for name in names}
    if path is not None:
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"config file {path}: not found") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"config file {path}: not valid TOML ({exc})") from None
        for sec_name, values in data.items():
            if not isinstance(values, dict):
                raise ConfigError(f"{path}: '{sec_name}' must be a [section] table")
            for key, value in values.items():
                _apply(cfg, sec_name, key, value, where=f"{path}: {sec_name}.{key}")
    for item in overrides:
        sec_name, key, value = parse_override(item)
        _apply(cfg, sec_name, key, value, where=f"--set {item}")
    return cfg


def parse_numbers(text: str, counts: tuple[int, ...], what: str) -> tuple[float, ...]:
    """``text`` as comma-separated finite numbers ("x,y", "x,y,theta", ...), as many as one of ``counts``.

    A ValueError names ``what`` (an option, an origin), says what was expected and what was given.
    """
    try:
        values = tuple(float(v) for v in str(text).split(","))
    except ValueError:
        values = ()
    if len(values) not in counts or not all(math.isfinite(v) for v in values):
        expected = " or ".join(str(c) for c in counts)
        raise ValueError(f"{what}: expected {expected} comma-separated finite numbers, got {text!r}")
    return values


def parse_override(item: str) -> tuple[str, str, Any]:
    """Parse 'section.key=value' (value in TOML syntax; bare words are strings)."""
    if "=" not in item or "." not in item.split("=", 1)[0]:
        raise ConfigError(f"--set {item!r}: expected section.key=value")
    dotted, text = item.split("=", 1)
    sec_name, key = dotted.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    return sec_name, key.strip(), value


def _apply(cfg: dict, sec_name: str, key: str, value: Any, *, where: str) -> None:
    section = REGISTRY.get(sec_name)
    if section is None:
        raise ConfigError(f"{where}: unknown section [{sec_name}]; known: {', '.join(sorted(REGISTRY))}")
    param = section.params.get(key)
    if param is None:
        raise ConfigError(f"{where}: unknown key '{key}' in [{sec_name}]; known: {', '.join(sorted(section.params))}")
    cfg.setdefault(sec_name, section.defaults())[key] = param.check(value, where)


def to_toml(cfg: dict[str, dict[str, Any]]) -> str:
    """Render a config as TOML, each parameter annotated with unit, range and description."""
    lines: list[str] = []
    for sec_name, values in cfg.items():
        lines.append(f"[{sec_name}]")
        section = REGISTRY[sec_name]
        for key, value in values.items():
            p = section.params[key]
            unit = f" [{p.unit}]" if p.unit else ""
            lines.append(f"# {p.description}{unit}; {p.allowed_text()}; default {_toml_value(p.default)}")
            lines.append(f"{key} = {_toml_value(value)}")
        lines.append("")
    return "\n".join(lines)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)
