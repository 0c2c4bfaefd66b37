"""The campaign file: a grid of ``ExperimentConfig`` fields × controllers × seeds, as cells.

Tables of ``CAMPAIGN.toml`` (docs/results.md shows a full example):

- ``[campaign]``: ``name``, ``controllers`` (one per cell), ``seeds`` (an array, or
  ``{start, stop, step}`` with ``stop`` excluded), ``references`` (paired ratios of every
  controller against these), ``headline`` (the metric of the live table), ``diverged_max_err_m``,
  ``cell_timeout_s``, ``workers``, ``engine``, ``address``;
- ``[experiment]``: any ``ExperimentConfig`` field, held for every cell;
- ``[grid]``: any ``ExperimentConfig`` field as an array of values, each one a condition; the
  conditions are the product of the arrays in file order. A field whose type is a table (e.g.
  ``scenario_overrides``) may be given as a table of arrays, one axis per key.

Keys are matched against ``dataclasses.fields(ExperimentConfig)`` and converted with its type
hints, so a field added to ``ExperimentConfig`` is sweepable with no change here. A scenario given
as a string ending in ``.toml`` is that file's ``[scenario]`` table (relative to the campaign file).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from pmpc_offboard.campaign.cells import METRICS, cell_id, condition_id, jsonable
from pmpc_offboard.config import dataclass_from_dict, field_value, load_toml
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.experiment.reproduce import CONTROLLERS, ExperimentConfig

PLAN_SCHEMA: Final = "pmpc-offboard.campaign-plan/1"
ENGINES: Final = ("local", "ray")
#: ExperimentConfig fields a campaign sets itself (one controller and one seed per cell).
_PER_CELL: Final = {"controllers": "campaign.controllers", "seed": "campaign.seeds"}
_CAMPAIGN_KEYS: Final = ("name", "controllers", "seeds", "references", "headline",
                         "diverged_max_err_m", "cell_timeout_s", "workers", "engine", "address")
_DEFAULT_REFERENCES: Final = ("nominal_mpc", "oracle_mpc")


@dataclass(frozen=True)
class Settings:
    """The ``[campaign]`` table."""

    name: str
    controllers: tuple[str, ...]
    seeds: tuple[int, ...]
    #: every controller's paired ratio is taken against each of these
    references: tuple[str, ...]
    #: dotted summary key of the metric the live view tabulates
    headline: str = "rmse_m.post_change"
    #: [m] a finished run whose max error exceeds this counts as diverged
    diverged_max_err_m: float = 2.0
    #: [s] wall-clock limit of one cell (None: none)
    cell_timeout_s: float | None = 1800.0
    workers: int | None = None
    engine: str = "local"
    address: str | None = None


@dataclass(frozen=True)
class Condition:
    """One point of the grid: every cell of it differs only in controller and seed."""

    id: str
    label: str
    #: the swept values, axis -> JSON value
    values: dict[str, Any]


@dataclass(frozen=True)
class Cell:
    """One run: a condition, a controller and a seed."""

    id: str
    condition: str
    controller: str
    seed: int
    config: ExperimentConfig


@dataclass(frozen=True)
class Plan:
    """Everything a campaign runs and how its report is built."""

    settings: Settings
    #: the ``[experiment]`` table as resolved (JSON form)
    experiment: dict[str, Any]
    axes: tuple[str, ...]
    conditions: tuple[Condition, ...]
    cells: tuple[Cell, ...]

    def to_json(self) -> dict[str, Any]:
        """Return ``plan.json`` (schema in docs/output-formats.md)."""
        s = self.settings
        return {
            "schema": PLAN_SCHEMA,
            "name": s.name,
            "controllers": list(s.controllers),
            "seeds": list(s.seeds),
            "references": list(s.references),
            "headline": s.headline,
            "diverged_max_err_m": s.diverged_max_err_m,
            "cell_timeout_s": s.cell_timeout_s,
            "experiment": self.experiment,
            "axes": list(self.axes),
            "conditions": [dataclasses.asdict(c) for c in self.conditions],
            "cells": [{"id": c.id, "condition": c.condition, "controller": c.controller,
                       "seed": c.seed} for c in self.cells],
        }


def _int(v: Any, where: str, lo: int = 0) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ConfigError(f"{where}: expected an integer >= {lo}, got {v!r}")
    return v


def _names(v: Any, where: str) -> tuple[str, ...]:
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise ConfigError(f"{where}: expected an array of names, got {v!r}")
    if len(set(v)) != len(v):
        raise ConfigError(f"{where}: repeated names in {v!r}")
    return tuple(v)


def _seeds(v: Any) -> tuple[int, ...]:
    where = "campaign.seeds"
    if isinstance(v, Mapping):
        unknown = sorted(set(v) - {"start", "stop", "step"})
        if unknown or "stop" not in v:
            raise ConfigError(f"{where}: a range is {{start, stop, step}} with stop excluded; "
                              f"got {dict(v)!r}")
        seeds = tuple(range(_int(v.get("start", 0), f"{where}.start"),
                            _int(v["stop"], f"{where}.stop"),
                            _int(v.get("step", 1), f"{where}.step", lo=1)))
    elif isinstance(v, list):
        seeds = tuple(_int(s, f"{where}[{i}]") for i, s in enumerate(v))
    else:
        raise ConfigError(f"{where}: expected an array of seeds or {{start, stop}}, got {v!r}")
    if not seeds:
        raise ConfigError(f"{where}: no seeds")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"{where}: repeated seeds in {list(seeds)}")
    return seeds


def _settings(table: Any, default_name: str) -> Settings:
    if not isinstance(table, Mapping):
        raise ConfigError("[campaign] must be a table")
    unknown = sorted(set(table) - set(_CAMPAIGN_KEYS))
    if unknown:
        raise ConfigError(f"unknown key(s) {', '.join('campaign.' + k for k in unknown)}; "
                          f"known: {', '.join(_CAMPAIGN_KEYS)}")
    for key in ("controllers", "seeds"):
        if key not in table:
            raise ConfigError(f"campaign.{key} is required")
    controllers = _names(table["controllers"], "campaign.controllers")
    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad or not controllers:
        raise ConfigError(f"campaign.controllers: unknown {bad or 'empty list'}; "
                          f"choose from {', '.join(CONTROLLERS)}")
    if "references" in table:
        refs = _names(table["references"], "campaign.references")
        missing = [r for r in refs if r not in controllers]
        if missing:
            raise ConfigError(f"campaign.references: {missing} not in campaign.controllers")
    else:
        refs = tuple(r for r in _DEFAULT_REFERENCES if r in controllers)
    headline = table.get("headline", "rmse_m.post_change")
    if headline not in [m[0] for m in METRICS]:
        raise ConfigError(f"campaign.headline: {headline!r} unknown; choose from "
                          f"{', '.join(m[0] for m in METRICS)}")
    div = table.get("diverged_max_err_m", 2.0)
    if isinstance(div, bool) or not isinstance(div, int | float) or not div > 0:
        raise ConfigError(f"campaign.diverged_max_err_m: expected a number > 0, got {div!r}")
    timeout = table.get("cell_timeout_s", 1800.0)
    if timeout is not None and (isinstance(timeout, bool) or not isinstance(timeout, int | float)
                                or not (math.isfinite(timeout) and timeout > 0)):
        raise ConfigError(f"campaign.cell_timeout_s: expected a number > 0, got {timeout!r}")
    workers = table.get("workers")
    engine = table.get("engine", "local")
    if engine not in ENGINES:
        raise ConfigError(f"campaign.engine: {engine!r} unknown; choose from {', '.join(ENGINES)}")
    address = table.get("address")
    if address is not None and not isinstance(address, str):
        raise ConfigError(f"campaign.address: expected a string, got {address!r}")
    name = table.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise ConfigError(f"campaign.name: expected a non-empty string, got {name!r}")
    return Settings(
        name=name, controllers=controllers, seeds=_seeds(table["seeds"]), references=refs,
        headline=headline, diverged_max_err_m=float(div),
        cell_timeout_s=None if timeout is None else float(timeout),
        workers=None if workers is None else _int(workers, "campaign.workers", lo=1),
        engine=engine, address=address,
    )


def _is_table_field(name: str) -> bool:
    tp = typing.get_type_hints(ExperimentConfig)[name]
    return tp is dict or typing.get_origin(tp) in (dict, Mapping)


def _scenario_value(v: Any, base_dir: Path, where: str) -> tuple[Any, str]:
    """Return a scenario value with ``*.toml`` files read, and its label."""
    if isinstance(v, str) and v.endswith(".toml"):
        path = (base_dir / v).resolve()
        doc = load_toml(path)
        table = doc.get("scenario", doc)
        if not isinstance(table, Mapping):
            raise ConfigError(f"{where}: {path} has no [scenario] table")
        return dict(table), Path(v).stem
    if isinstance(v, Mapping):
        return v, str(v.get("name", v.get("base", "custom")))
    return v, str(v)


def _label(v: Any) -> str:
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_label(x) for x in v) + "]"
    if isinstance(v, float):
        return f"{v:g}"
    return str(jsonable(v))


def _check_key(key: str, where: str) -> None:
    if key in _PER_CELL:
        raise ConfigError(f"{where}.{key}: a cell has one {key[:-1] if key.endswith('s') else key}"
                          f"; set {_PER_CELL[key]} instead")
    known = [f.name for f in dataclasses.fields(ExperimentConfig) if f.init]
    if key not in known:
        raise ConfigError(f"{where}.{key}: unknown key; known: {', '.join(sorted(known))}")


_Axis = tuple[str, str, str | None, list[tuple[Any, str]]]


def _axes(grid: Any, base_dir: Path) -> list[_Axis]:
    """Return the grid's axes: (axis name, field, sub-key or None, [(value, label)])."""
    if not isinstance(grid, Mapping):
        raise ConfigError("[grid] must be a table")
    axes: list[_Axis] = []
    for key, values in grid.items():
        _check_key(key, "grid")
        if _is_table_field(key) and isinstance(values, Mapping):
            for sub, sub_values in values.items():
                where = f"grid.{key}.{sub}"
                if not isinstance(sub_values, list) or not sub_values:
                    raise ConfigError(f"{where}: expected a non-empty array of values")
                axes.append((f"{key}.{sub}", key, str(sub),
                             [(v, _label(v)) for v in sub_values]))
            continue
        where = f"grid.{key}"
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{where}: expected a non-empty array of values, one per condition")
        points = []
        for i, v in enumerate(values):
            if key == "scenario":
                v, label = _scenario_value(v, base_dir, f"{where}[{i}]")
            else:
                label = _label(v)
            field_value(ExperimentConfig, key, v, f"{where}[{i}]")
            points.append((v, label))
        axes.append((key, key, None, points))
    names = [a[0] for a in axes]
    if len(set(names)) != len(names):
        raise ConfigError(f"[grid]: an axis is given twice in {names}")
    return axes


def load_plan(path: Path) -> Plan:
    """Read the campaign file at ``path`` and return its plan; ConfigError names any bad key."""
    doc = load_toml(path)
    return plan_from_dict(doc, path.parent, default_name=path.stem)


def plan_from_dict(doc: Mapping[str, Any], base_dir: Path, default_name: str) -> Plan:
    """Return the plan of a parsed campaign file (``base_dir`` resolves scenario files)."""
    unknown = sorted(set(doc) - {"campaign", "experiment", "grid"})
    if unknown:
        raise ConfigError(f"unknown table(s) {unknown}; a campaign file has [campaign], "
                          "[experiment] and [grid]")
    if "campaign" not in doc:
        raise ConfigError("the campaign file needs a [campaign] table")
    settings = _settings(doc["campaign"], default_name)
    fixed_in = doc.get("experiment", {})
    if not isinstance(fixed_in, Mapping):
        raise ConfigError("[experiment] must be a table")
    fixed: dict[str, Any] = {}
    for key, v in fixed_in.items():
        _check_key(key, "experiment")
        if key == "scenario":
            v, _ = _scenario_value(v, base_dir, "experiment.scenario")
        field_value(ExperimentConfig, key, v, f"experiment.{key}")
        fixed[key] = v
    axes = _axes(doc.get("grid", {}), base_dir)
    clash = sorted({a[1] for a in axes if a[2] is None} & set(fixed))
    if clash:
        raise ConfigError(f"{clash} both in [experiment] and [grid]: give each field once")

    conditions: list[Condition] = []
    cells: list[Cell] = []
    seen: set[str] = set()
    for point in itertools.product(*[a[3] for a in axes]):
        table = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in fixed.items()}
        values: dict[str, Any] = {}
        labels = []
        for (axis, field, sub, _), (v, label) in zip(axes, point, strict=True):
            if sub is None:
                table[field] = v
            else:
                table[field] = {**table.get(field, {}), sub: v}
            values[axis] = jsonable(v)
            labels.append(f"{sub or axis}={label}")
        label = ", ".join(labels) if labels else "all"
        cond_id = ""
        for controller in settings.controllers:
            for seed in settings.seeds:
                try:
                    cfg = dataclass_from_dict(
                        ExperimentConfig, {**table, "controllers": [controller], "seed": seed},
                        "experiment")
                except ConfigError as err:
                    raise ConfigError(f"condition {label}, {controller}, seed {seed}: {err}"
                                      ) from err
                cid = cell_id(cfg)
                if cid in seen:
                    raise ConfigError(f"condition {label}: the same cell twice (two grid "
                                      "values resolve to one configuration)")
                seen.add(cid)
                cond_id = condition_id(cfg)
                cells.append(Cell(cid, cond_id, controller, seed, cfg))
        conditions.append(Condition(cond_id, label, values))
    return Plan(settings, jsonable(fixed), tuple(a[0] for a in axes), tuple(conditions),
                tuple(cells))


def check_plan_json(d: Any) -> dict[str, Any]:
    """Return ``d`` if it is a ``plan.json`` of this version; ConfigError when it is not."""
    if not isinstance(d, Mapping):
        raise ConfigError("plan.json: not a JSON object")
    if d.get("schema") != PLAN_SCHEMA:
        raise ConfigError(f"plan.json: schema {d.get('schema')!r} is not {PLAN_SCHEMA}")
    return dict(d)


def describe(plan: Plan) -> Sequence[str]:
    """Return human-readable lines on what ``plan`` runs."""
    s = plan.settings
    return [
        f"campaign {s.name!r}: {len(plan.cells)} cells = {len(plan.conditions)} condition(s) x "
        f"{len(s.controllers)} controller(s) x {len(s.seeds)} seed(s)",
        f"  controllers: {', '.join(s.controllers)}",
        f"  swept: {', '.join(plan.axes) or 'nothing'}",
    ]
