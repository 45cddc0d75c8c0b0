"""Reading fields of parsed TOML tables for the configuration loaders (scenarios, experiments).

Each helper checks one field's presence, type or shape and raises
:class:`control.errors.ConfigError` whose message names the field by its dotted path
(``field 'vehicle.max_speed' = 'fast' must be of type float``); the loader prefixes the file.
Unknown keys are errors, so a misspelt option is never silently ignored.

>>> from flocklab.toml_fields import get, known
>>> get({"dt": 1}, "dt", float)
1.0
>>> known({"dtt": 0.1}, {"dt"}, "rates.")
Traceback (most recent call last):
...
control.errors.ConfigError: unknown field 'rates.dtt' (known: dt)
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Iterator, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from control.errors import ConfigError
from robots.errors import RobotConfigError
from robots.model import KheperaModel

__all__ = ["MISSING", "ROBOT_FIELDS", "builtin_files", "get", "known", "read_toml", "resolve_file", "robot_model", "table", "vector", "wrap"]

#: Marks a field without a default: a missing one is an error.
MISSING = object()


def builtin_files(folder: str) -> list[str]:
    """Names (without ``.toml``) of the files shipped in ``flocklab/<folder>``."""
    root = resources.files("flocklab") / folder
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def resolve_file(spec: str, folder: str, what: str) -> Path:
    """Path of a file given as a built-in name (of ``flocklab/<folder>``) or a file path."""
    candidate = resources.files("flocklab") / folder / f"{spec}.toml"
    if "/" not in spec and not spec.endswith(".toml") and candidate.is_file():
        return Path(str(candidate))
    path = Path(spec)
    if not path.is_file():
        raise ConfigError(
            f"{what} {spec!r} is neither a built-in ({', '.join(builtin_files(folder))}) nor a file"
        )
    return path


def read_toml(path: Path) -> dict[str, Any]:
    """The parsed document at ``path``; an unreadable or malformed file is a ``ConfigError``
    naming it."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def known(values: Mapping[str, Any], names: set[str], prefix: str) -> None:
    """Raise on the first key of ``values`` that is not in ``names``."""
    unknown = sorted(set(values) - names)
    if unknown:
        raise ConfigError(f"unknown field '{prefix}{unknown[0]}' (known: {', '.join(sorted(names))})")


def tables(items: Any, key: str, names: set[str], *, at_least_one: str | None = None
           ) -> Iterator[tuple[int, str, Mapping[str, Any]]]:
    """The entries of the array of tables ``key`` (``[[key]]``): ``(index, prefix, entry)`` each,
    its keys checked against ``names``. ``at_least_one`` names the entries when one is required."""
    if not isinstance(items, list) or (at_least_one is not None and not items):
        more = f" with at least one {at_least_one}" if at_least_one is not None else ""
        raise ConfigError(f"field '{key}' must be an array of tables ([[{key}]]){more}")
    for k, item in enumerate(items):
        if not isinstance(item, Mapping):
            raise ConfigError(f"field '{key}[{k}]' must be a table")
        prefix = f"{key}[{k}]."
        known(item, names, prefix)
        yield k, prefix, item


def table(data: Mapping[str, Any], key: str, names: set[str], prefix: str = "") -> Mapping[str, Any]:
    """Sub-table ``key`` of ``data`` (empty when absent), its keys checked against ``names``."""
    value = data.get(key, {})
    if not isinstance(value, Mapping):
        raise ConfigError(f"field '{prefix}{key}' must be a table")
    known(value, names, f"{prefix}{key}.")
    return value


def get(values: Mapping[str, Any], key: str, kind: type, default: Any = MISSING, *, prefix: str = "") -> Any:
    """Field ``key`` of type ``kind`` (an integer is accepted as a float; a bool is no integer;
    a float must be finite)."""
    if key not in values:
        if default is MISSING:
            raise ConfigError(f"field '{prefix}{key}' is missing")
        return default
    value = values[key]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if kind is int and isinstance(value, bool) or not isinstance(value, kind):
        raise ConfigError(f"field '{prefix}{key}' = {value!r} must be of type {kind.__name__}")
    if kind is float and not math.isfinite(value):
        raise ConfigError(f"field '{prefix}{key}' = {value!r} must be a finite number")
    return value


def vector(values: Mapping[str, Any], key: str, prefix: str, default: Any) -> tuple[float, ...] | None:
    """Field ``key`` as a tuple of finite numbers, or ``default`` when absent."""
    if key not in values:
        return default
    value = values[key]
    ok = isinstance(value, list) and all(
        isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in value
    )
    if not ok:
        raise ConfigError(f"field '{prefix}{key}' = {value!r} must be a list of numbers")
    return tuple(float(x) for x in value)


def wrap(prefix: str, cls: type, values: dict[str, Any]) -> Any:
    """``cls(**values)`` with unknown keys and the class's own validation errors reported under
    ``[prefix]``."""
    names = {f.name for f in dataclasses.fields(cls)}
    known(values, names, prefix)
    try:
        return cls(**values)
    except (ConfigError, RobotConfigError, TypeError) as exc:
        raise ConfigError(f"[{prefix.rstrip('.')}] {exc}") from None


#: The robot-model fields a configuration file may set, by their name in the file.
ROBOT_FIELDS = {"max_speed", "max_turn_rate_deg", "wheel_base"}


def robot_model(values: Mapping[str, Any], prefix: str) -> KheperaModel:
    """The :class:`robots.KheperaModel` with the file's ``max_speed`` (m/s),
    ``max_turn_rate_deg`` (deg/s) and ``wheel_base`` (m); other keys of ``values`` are ignored
    here (the caller checks them)."""
    robot: dict[str, float] = {}
    for key, name in (("max_speed", "v_max"), ("wheel_base", "wheel_base_m")):
        if key in values:
            robot[name] = get(values, key, float, prefix=prefix)
    if "max_turn_rate_deg" in values:
        robot["omega_max"] = math.radians(get(values, "max_turn_rate_deg", float, prefix=prefix))
    return wrap(prefix, KheperaModel, robot)
