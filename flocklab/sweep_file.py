"""Sweep files: a scenario, the parameter values to run it with, and the seeds (docs/sweeps.md).

A sweep file is TOML. It names a scenario (a built-in name or a file path, relative to the sweep
file), fixed changes to it (``[set]``), a grid of values (``[grid]``: every combination) and/or a
list of parameter sets (``[[sets]]``: each one combined with every grid point), and the seeds.
Fields are the scenario file's, written with dots (``nsb.lambda_lattice``, ``vehicle.model``,
``noise.delay_ticks``); ``agents`` and ``dim`` act as ``flocklab sim --agents/--dim`` (the start
area keeps the scenario's density). Everything is validated at load, every run's scenario
included, and every error names the sweep file and its field.

>>> from flocklab.sweep_file import from_mapping
>>> sweep = from_mapping({"scenario": "paper-7", "seeds": 2, "grid": {"r": [0.3, 0.35]}})
>>> [run.key for run in sweep.runs]
['r=0.3;seed=0', 'r=0.3;seed=1', 'r=0.35;seed=0', 'r=0.35;seed=1']
>>> sweep.runs[2].scenario.r, sweep.runs[2].scenario.seed
(0.35, 0)
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from control.errors import ConfigError
from flocklab import scenario as scen
from flocklab.toml_fields import builtin_files, get, known, read_toml, resolve_file

MAX_RUNS = 1_000_000
"""Most runs of one sweep (parameter sets times seeds): a typo in a grid should not queue a year."""

#: Scenario fields a sweep may not set: the seeds come from ``seeds``, names are the sweep's.
RESERVED = {"seed", "name", "description"}

#: Fields applied as ``flocklab sim``'s options rather than written into the scenario's table.
AS_OPTIONS = ("agents", "dim")

_TOP = {"name", "description", "scenario", "seeds", "set", "grid", "sets"}

_NO_SEEDS = object()

Value = bool | int | float | str | tuple[float, ...]


@dataclass(frozen=True)
class Run:
    """One task of a sweep: a parameter set and a seed.

    Attributes
    ----------
    key:
        Stable text of the parameters (fields sorted by name) and the seed, e.g.
        ``nsb.lambda_lattice=0.5;r=0.3;seed=4``: the identity of the run in the results.
    seed:
        Seed of the start configuration and the noise.
    params:
        The swept fields of this run and their values, in the sweep's field order (a field that
        this run's parameter set does not name is absent).
    scenario:
        The validated scenario of the run, seed included.
    """

    key: str
    seed: int
    params: Mapping[str, Value]
    scenario: scen.Scenario


@dataclass(frozen=True)
class Sweep:
    """A validated sweep.

    Attributes
    ----------
    name, description:
        From the file (the name defaults to the file's stem).
    path:
        The sweep file, or ``None`` when built from a mapping.
    scenario:
        The scenario as the file names it.
    fields:
        The swept fields in the file's order (grid first, then the sets').
    kinds:
        Each swept field's value kind: ``"bool"``, ``"int"``, ``"float"``, ``"str"`` or
        ``"vector"`` (a list of numbers); ints and floats mixed make a float field.
    seeds:
        The seeds every parameter set runs with.
    runs:
        Every (parameter set, seed), parameter sets in the file's order, seeds within each.
    fingerprint:
        Hash of the scenario with ``[set]`` applied (before the swept fields): results written
        under another fingerprint belong to another sweep.
    """

    name: str
    description: str
    path: Path | None
    scenario: str
    fields: tuple[str, ...]
    kinds: Mapping[str, str]
    seeds: tuple[int, ...]
    runs: tuple[Run, ...]
    fingerprint: str


def builtin_names() -> list[str]:
    """Names of the sweeps shipped in ``flocklab/sweeps``."""
    return builtin_files("sweeps")


def load(spec: str | Path) -> Sweep:
    """Load and validate a sweep file (a built-in name or a path); errors name the file and field."""
    path = resolve_file(str(spec), "sweeps", "sweep")
    data = read_toml(path)
    try:
        return from_mapping(data, path=path)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def from_mapping(data: Mapping[str, Any], *, path: Path | None = None) -> Sweep:
    """Build a :class:`Sweep` from the TOML layout of a sweep file (``path`` locates a relative
    scenario path and gives the default name)."""
    known(data, _TOP, "")
    name = get(data, "name", str, path.stem if path is not None else "sweep")
    description = get(data, "description", str, "")
    spec = get(data, "scenario", str)
    base_path = _scenario_path(spec, path)
    try:
        base_data = read_toml(base_path)
        scen.from_mapping(base_data, default_name=base_path.stem)
    except ConfigError as exc:
        raise ConfigError(f"field 'scenario' = {spec!r}: {exc}") from None
    seeds = _seeds(data)
    fixed = _leaves(get(data, "set", dict, {}))
    for field, _ in fixed:
        _check_field(field, f"set.{field}")
    grid = _grid(data)
    sets = _sets(data)
    fields = tuple(dict.fromkeys([f for f, _ in grid] + [f for s in sets for f in s]))
    for field in fields:
        if field in dict(fixed):
            where = "grid" if field in dict(grid) else "sets"
            raise ConfigError(f"field '{where}.{field}' is also in [set]: give it one place")
    kinds = _kinds(grid, sets)
    combos = _combinations(grid, sets, kinds)
    if len(combos) * len(seeds) > MAX_RUNS:
        raise ConfigError(f"{len(combos)} parameter sets x {len(seeds)} seeds make more than {MAX_RUNS} runs")
    base_name = get(base_data, "name", str, base_path.stem)
    base = _build(base_data, dict(fixed), base_name, lambda f: f"set.{f}")
    runs = []
    for k, params in enumerate(combos):
        where = _where(params, grid, k if sets else None)
        scenario = _build(base_data, {**dict(fixed), **params}, base_name, where)
        for s in seeds:
            runs.append(Run(run_key(params, s), s, params, dataclasses.replace(scenario, seed=s)))
    fingerprint = hashlib.sha256(repr(base).encode()).hexdigest()[:16]
    return Sweep(name, description, path, spec, fields, kinds, seeds, tuple(runs), fingerprint)


def run_key(params: Mapping[str, Value], seed: int) -> str:
    """The stable key of a run: ``field=value`` sorted by field (values as JSON), then the seed.

    >>> from flocklab.sweep_file import run_key
    >>> run_key({"r": 0.3, "vehicle.model": "integrator", "agents": 7}, 2)
    'agents=7;r=0.3;vehicle.model="integrator";seed=2'
    """
    parts = [f"{f}={json.dumps(list(v) if isinstance(v, tuple) else v)}" for f, v in sorted(params.items())]
    return ";".join([*parts, f"seed={seed}"])


# -- reading the file ----------------------------------------------------------------------------


def _scenario_path(spec: str, sweep_path: Path | None) -> Path:
    if "/" not in spec and not spec.endswith(".toml") and spec in scen.builtin_names():
        return scen.resolve(spec)
    path = Path(spec)
    if not path.is_absolute() and sweep_path is not None:
        path = sweep_path.parent / path
    try:
        return resolve_file(str(path), "scenarios", "scenario")
    except ConfigError as exc:
        raise ConfigError(f"field 'scenario' = {spec!r}: {exc}") from None


def _seeds(data: Mapping[str, Any]) -> tuple[int, ...]:
    value = data.get("seeds", _NO_SEEDS)
    if value is _NO_SEEDS:
        raise ConfigError("field 'seeds' is missing (a number of seeds, or a list of them)")
    if isinstance(value, int) and not isinstance(value, bool):
        if value < 1:
            raise ConfigError(f"field 'seeds' = {value!r} must be >= 1 (seeds 0 to seeds - 1)")
        return tuple(range(value))
    ok = isinstance(value, list) and value and all(
        isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in value)
    if not ok:
        raise ConfigError(f"field 'seeds' = {value!r} must be a number >= 1 or a list of integers >= 0")
    if len(set(value)) != len(value):
        raise ConfigError(f"field 'seeds' = {value!r} repeats a seed")
    return tuple(value)


def _leaves(table: Mapping[str, Any]) -> list[tuple[str, Any]]:
    """``(dotted field, value)`` of a table whose nested tables are the scenario's (TOML dotted
    keys ``nsb.lambda_lattice = ...`` make nested tables too)."""
    out = []
    for key, value in table.items():
        if isinstance(value, Mapping):
            out += [(f"{key}.{f}", v) for f, v in _leaves(value)]
        else:
            out.append((key, value))
    return out


def _check_field(field: str, where: str) -> None:
    if field in RESERVED:
        hint = " (the seeds come from 'seeds')" if field == "seed" else ""
        raise ConfigError(f"field '{where}': a sweep does not set '{field}'{hint}")


def _value(value: Any, where: str) -> Value:
    if isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ConfigError(f"field '{where}' = {value!r} must be a finite number")
        return value
    if isinstance(value, list) and value and all(
            isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in value):
        return tuple(float(x) for x in value)
    raise ConfigError(f"field '{where}' = {value!r} must be a number, a boolean, a string or a list of numbers")


def _grid(data: Mapping[str, Any]) -> list[tuple[str, list[Value]]]:
    out = []
    for field, values in _leaves(get(data, "grid", dict, {})):
        where = f"grid.{field}"
        _check_field(field, where)
        if not isinstance(values, list) or not values:
            raise ConfigError(f"field '{where}' = {values!r} must be a non-empty list of values "
                              "(a single value goes in [set])")
        checked = [_value(v, f"{where}[{k}]") for k, v in enumerate(values)]
        if len(set(checked)) != len(checked):
            raise ConfigError(f"field '{where}' = {values!r} repeats a value")
        out.append((field, checked))
    return out


def _sets(data: Mapping[str, Any]) -> list[dict[str, Value]]:
    if "sets" not in data:
        return []
    items = data["sets"]
    if not isinstance(items, list) or not items:
        raise ConfigError("field 'sets' must be an array of tables ([[sets]]) with at least one parameter set")
    out = []
    for k, item in enumerate(items):
        if not isinstance(item, Mapping):
            raise ConfigError(f"field 'sets[{k}]' must be a table")
        entry = {}
        for field, value in _leaves(item):
            where = f"sets[{k}].{field}"
            _check_field(field, where)
            entry[field] = _value(value, where)
        if not entry:
            raise ConfigError(f"field 'sets[{k}]' names no field")
        out.append(entry)
    return out


def _kind(value: Value) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, tuple):
        return "vector"
    return {int: "int", float: "float", str: "str"}[type(value)]


def _kinds(grid: list[tuple[str, list[Value]]], sets: list[dict[str, Value]]) -> dict[str, str]:
    seen: dict[str, set[str]] = {}
    for field, values in grid:
        seen.setdefault(field, set()).update(_kind(v) for v in values)
    for entry in sets:
        for field, value in entry.items():
            seen.setdefault(field, set()).add(_kind(value))
    kinds = {}
    for field, found in seen.items():
        if found == {"int", "float"}:
            found = {"float"}
        if len(found) != 1:
            where = "grid" if field in dict(grid) else "sets"
            raise ConfigError(f"field '{where}.{field}' mixes values of kinds {', '.join(sorted(found))}")
        kinds[field] = found.pop()
    return kinds


def _combinations(grid: list[tuple[str, list[Value]]], sets: list[dict[str, Value]],
                  kinds: Mapping[str, str]) -> list[dict[str, Value]]:
    """Every set combined with every grid point (grid in the file's order, the last field
    fastest); ints of a float field become floats, so the key of 1 and 1.0 is one."""
    size = math.prod(len(values) for _, values in grid) * max(1, len(sets))
    if size > MAX_RUNS:
        raise ConfigError(f"the grid and sets make {size} parameter sets, more than {MAX_RUNS}")
    points = [dict(zip([f for f, _ in grid], combo, strict=True))
              for combo in itertools.product(*(values for _, values in grid))]
    combos = [{**s, **p} for s in (sets or [{}]) for p in points]
    return [{f: float(v) if kinds[f] == "float" else v for f, v in c.items()} for c in combos]


def _where(params: Mapping[str, Value], grid: list[tuple[str, list[Value]]], set_index: int | None):
    """The sweep field to blame for an error of one of this run's scenario fields."""
    grid_fields = {f for f, _ in grid}

    def where(field: str) -> str:
        if field in grid_fields:
            return f"grid.{field}"
        if field in params and set_index is not None:
            return f"sets[{set_index}].{field}"
        return f"set.{field}"

    return where


def _build(base_data: Mapping[str, Any], changes: Mapping[str, Any], name: str, where: Any) -> scen.Scenario:
    """The scenario of the base file with ``changes`` applied and validated; an error names the
    sweep field that set the scenario field at fault."""
    data = copy.deepcopy(dict(base_data))
    options = {f: v for f, v in changes.items() if f in AS_OPTIONS}
    for field, value in changes.items():
        if field in AS_OPTIONS:
            continue
        *tables_, leaf = field.split(".")
        node = data
        for k, part in enumerate(tables_):
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"field '{where(field)}': '{'.'.join(tables_[:k + 1])}' is not a table of the scenario")
        node[leaf] = list(value) if isinstance(value, tuple) else value
    try:
        scenario = scen.from_mapping(data, default_name=name)
        for field, value in options.items():
            if not isinstance(value, int) or isinstance(value, bool):
                raise ConfigError(f"field '{field}' = {value!r} must be of type int")
        return scen.with_overrides(scenario, **options)
    except ConfigError as exc:
        raise ConfigError(_blame(exc, changes, where)) from None


def _blame(exc: ConfigError, changes: Mapping[str, Any], where: Any) -> str:
    """The scenario's error, prefixed with the sweep field that set the field it names."""
    text = str(exc)
    named = re.findall(r"field '([^']+)'", text)
    table = re.match(r"\[(\w+)\]", text)
    for name in named:
        candidates = [name] + ([f"{table.group(1)}.{name}"] if table else [])
        if name == "start.side" and "agents" in changes:
            candidates.append("agents")
        if name in ("vehicle", "dim"):
            candidates += ["vehicle.model", "dim"]
        for field in candidates:
            if field in changes:
                return f"field '{where(field)}' = {_shown(changes[field])}: scenario {text}"
    if table:  # a parameter class's own message: "[noise] MeasurementNoise.delay_ticks must be ..."
        for field in changes:
            head, _, leaf = field.rpartition(".")
            if head == table.group(1) and re.search(rf"\b{re.escape(leaf)}\b", text):
                return f"field '{where(field)}' = {_shown(changes[field])}: scenario {text}"
    listed = ", ".join(f"{f} = {_shown(v)}" for f, v in changes.items())
    return f"with {listed}: scenario {text}" if listed else f"scenario {text}"


def _shown(value: Any) -> str:
    return repr(list(value)) if isinstance(value, tuple) else repr(value)
