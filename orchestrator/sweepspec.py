"""The sweep spec of ``trackcosim sweep``: parsing, checks, the run list and the
results table (``sweep.csv``) it defines.

A sweep spec (TOML or YAML) names a base case and the parameters to vary::

    case = "abc-ssmo"              # one of components.scenario.CASES
    engine = "fmi"                 # or "direct"; --engine overrides it
    stop_time = 30.0               # optional; default: the scenario's
    step_size = 0.1                # optional; default: the scenario's
    combine = "product"            # or "zip"
    zip = [["observer.kg3", "observer.kg4"]]   # groups zipped, then producted (optional)
    compare_direct = false         # fmi engine: also run the direct engine per run
    save_timeseries = false        # DIR/runs/<run id>/timeseries.csv per run

    [fixed]                        # set in every run
    "plant.slip_profile" = "random"

    [parameters]
    "observer.kg3" = [1.0, 2.5, 4.0]                                  # grid values
    "observer.xi_ang" = {start = 0.2, stop = 0.8, num = 4}            # linear range
    "observer.kg2" = {start = 0.1, stop = 10, num = 5, scale = "log"} # log range
    "master.step_size" = {start = 0.05, stop = 0.2, step = 0.05}      # range by step
    "plant.slip_seed" = {distribution = "integer", low = 0, high = 99999, num = 40, seed = 1}
    "plant.slip_scale" = {distribution = "uniform", low = 0.5, high = 1.5, num = 40, seed = 2}
    "plant.iL_const" = {distribution = "normal", mean = 0.1, std = 0.02, num = 8, seed = 3}
    "observer.switching" = {distribution = "choice", choices = ["soft", "sign"], num = 4, seed = 4}

Parameters are ``component.parameter``; TOML also accepts ``[parameters.plant]`` tables.
Special parameters: ``master.step_size`` and ``master.stop_time`` (communication step and
stop time, s), and the test hook ``debug.fault`` (``"none"``, ``"raise"``: the run fails,
``"exit"``: the run ends its worker process).  Random samples are drawn with
``numpy.random.default_rng(seed)`` and are therefore the same on every call; range values
are rounded to 12 significant digits (0.05 steps give 0.15).  The run list
(run ids ``r0000``, ``r0001``, ... in product/zip order) is a function of the spec alone,
which is what ``--resume`` relies on.  Integer bounds are inclusive.

The whole spec is checked before any run: unknown keys, components and parameters (with
close matches), types, ranges, non-finite numbers, the parameter ranges of the blocks,

The run list's CSV: ``DIR/sweep.csv``, one row per run (run id, varied parameters, every
metric of :func:`components.metrics.compute_metrics`, ``steps``, status, error, wall time,
CPU time, worker); for a run id listed several times, the last row counts.
"""

from __future__ import annotations

import csv
import dataclasses
import difflib
import hashlib
import json
import math
import os
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import product
from pathlib import Path
from typing import Any

from .errors import TrackcosimError

__all__ = [
    "CSV_NAME",
    "META_NAME",
    "Axis",
    "Run",
    "SweepSpec",
    "SweepSpecError",
    "csv_columns",
    "format_value",
    "load_spec",
    "make_task",
    "metric_names",
    "parse_value",
    "plan_digest",
    "plan_runs",
    "read_rows",
    "run_list",
    "run_settings",
]

CSV_NAME = "sweep.csv"
META_NAME = "sweep.json"
SPECIAL = {"master": ("step_size", "stop_time"), "debug": ("fault",)}
FAULTS = ("none", "raise", "exit")
TOP_KEYS = ("name", "description", "case", "engine", "stop_time", "step_size", "combine",
            "zip", "fixed", "parameters", "save_timeseries", "compare_direct")
RANGE_KEYS = ("start", "stop", "num", "step", "scale")
RANDOM_KEYS = {
    "uniform": ("low", "high"),
    "normal": ("mean", "std"),
    "integer": ("low", "high"),
    "choice": ("choices",),
}
STATUS_COLUMNS = ("status", "error", "wall_time_s", "cpu_time_s", "worker")
EXTRA_METRICS = ("steps",)
DIRECT_METRICS = ("max_abs_diff_vs_direct", "direct_wall_time_s")


class SweepSpecError(TrackcosimError, ValueError):
    """A sweep spec (or a sweep directory) is invalid; the message lists every problem."""

    def __init__(self, source: str, problems: str | Sequence[str]) -> None:
        self.source = source
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        if len(self.problems) == 1:
            text = f"sweep spec {source}: {self.problems[0]}"
        else:
            text = (f"sweep spec {source} has {len(self.problems)} problems: "
                    + " ".join(f"({i}) {p};" for i, p in enumerate(self.problems, 1))[:-1])
        super().__init__(text)


# ---------------------------------------------------------------------------------------
# the spec
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Axis:
    """One varied parameter and its values (native Python values, in run order)."""

    name: str
    values: tuple[Any, ...]
    kind: str  # "values", "range" or "random"


@dataclass(frozen=True)
class SweepSpec:
    """A parsed, validated sweep spec (see the module docstring)."""

    path: str
    name: str
    case: str
    engine: str = "fmi"
    stop_time: float = 30.0
    step_size: float = 0.1
    fixed: dict[str, Any] = field(default_factory=dict)
    axes: tuple[Axis, ...] = ()
    groups: tuple[tuple[str, ...], ...] = ()
    save_timeseries: bool = False
    compare_direct: bool = False
    description: str = ""

    @property
    def parameters(self) -> list[str]:
        """Names of the varied parameters (the parameter columns of ``sweep.csv``)."""
        return [a.name for a in self.axes]

    def with_changes(self, **changes: Any) -> SweepSpec:
        """A copy with some fields replaced (e.g. ``stop_time``, ``engine``)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class Run:
    """One run of a sweep: its id and the values of the varied parameters."""

    run_id: str
    index: int
    values: dict[str, Any]


def _close(name: str, candidates: Iterable[str]) -> str:
    close = difflib.get_close_matches(name, list(candidates), n=3, cutoff=0.6)
    return f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _type_name(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a table"}.get(type(value), type(value).__name__)


def _native(value: Any) -> Any:
    """numpy scalars -> Python scalars (FMI setters and TOML/CSV want native values)."""
    item = getattr(value, "item", None)
    return item() if callable(item) and not isinstance(value, str | bytes) else value


def _read_document(path: Path) -> dict[str, Any]:
    where = str(path)
    if not path.is_file():
        raise SweepSpecError(where, "file not found; give a .toml or .yaml sweep spec "
                                    "(examples in orchestrator/sweeps/)")
    suffix = path.suffix.lower()
    text = path.read_text(encoding="utf-8")
    if suffix == ".toml":
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise SweepSpecError(where, f"not valid TOML: {exc}") from None
    elif suffix in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise SweepSpecError(where, f"not valid YAML: {exc}".replace("\n", " ")) from None
    else:
        raise SweepSpecError(where, f"unknown file type {suffix or '(none)'!r}; "
                                    "a sweep spec is .toml, .yaml or .yml")
    if not isinstance(data, dict):
        raise SweepSpecError(where, "the file must hold a table (key = value pairs) at the "
                                    f"top level, found {_type_name(data)}")
    return data


def _flatten(table: Any, key: str, problems: list[str]) -> dict[str, Any]:
    """``{"plant.a": x}`` or ``{"plant": {"a": x}}`` -> ``{"plant.a": x}``."""
    if table is None:
        return {}
    if not isinstance(table, dict):
        problems.append(f"'{key}' must be a table of \"component.parameter\" entries, "
                        f"found {_type_name(table)}")
        return {}
    out: dict[str, Any] = {}
    for name, value in table.items():
        name = str(name)
        if "." not in name and isinstance(value, dict):
            for param, inner in value.items():
                out[f"{name}.{param}"] = inner
        else:
            out[name] = value
    return out


class _Catalog:
    """What may be set: the blocks' declared parameters plus the special ones."""

    def __init__(self) -> None:
        from components.scenario import BLOCKS

        self.blocks = BLOCKS
        self.vars = {name: {v.name: v for v in block.PARAMETERS}
                     for name, block in BLOCKS.items()}

    @property
    def components(self) -> list[str]:
        return [*self.vars, *SPECIAL]

    def check_name(self, name: str, where: str) -> str | None:
        comp, dot, param = name.partition(".")
        if not dot or not comp or not param:
            return (f"{where}: {name!r} is not \"component.parameter\" (e.g. "
                    "\"observer.kg3\", \"master.step_size\")")
        if comp in SPECIAL:
            if param not in SPECIAL[comp]:
                return (f"{where}: {comp} has no parameter {param!r}{_close(param, SPECIAL[comp])}"
                        f" ({comp} parameters: {', '.join(SPECIAL[comp])})")
            return None
        if comp not in self.vars:
            return (f"{where}: unknown component {comp!r}{_close(comp, self.components)} "
                    f"(components: {', '.join(self.components)})")
        if param not in self.vars[comp]:
            return (f"{where}: {comp} has no parameter {param!r}"
                    f"{_close(param, self.vars[comp])} ({comp} parameters: "
                    f"{', '.join(self.vars[comp])})")
        return None

    def kind(self, name: str) -> str:
        comp, _, param = name.partition(".")
        if comp == "master":
            return "real"
        if comp == "debug":
            return "string"
        return self.vars[comp][param].kind

    def check_value(self, name: str, value: Any, where: str) -> tuple[Any, str | None]:
        """(converted value, None) or (None, problem)."""
        comp, _, param = name.partition(".")
        kind = self.kind(name)
        accepted = {"real": "a number", "integer": "a whole number", "boolean": "true or false",
                    "string": "a string"}[kind]
        bad_type = (
            (kind in ("real", "integer") and not _is_number(value))
            or (kind == "boolean" and not isinstance(value, bool))
            or (kind == "string" and not isinstance(value, str))
        )
        if bad_type:
            return None, f"{where}: got {value!r} ({_type_name(value)}); {name} takes {accepted}"
        if kind in ("real", "integer") and not math.isfinite(value):
            return None, f"{where}: got {value!r}; {name} must be a finite number"
        if comp == "master":
            if not value > 0:
                return None, f"{where}: {name} = {value!r} must be a positive number of seconds"
            return float(value), None
        if comp == "debug":
            if value not in FAULTS:
                return None, (f"{where}: {name} = {value!r}; choose one of "
                              f"{', '.join(map(repr, FAULTS))}")
            return value, None
        try:
            return self.vars[comp][param].check(comp, value), None
        except ValueError as exc:
            return None, f"{where}: {exc}"


def _range_values(name: str, spec: dict[str, Any], kind: str, where: str,
                  problems: list[str]) -> list[Any]:
    import numpy as np

    start, stop = spec.get("start"), spec.get("stop")
    num, step, scale = spec.get("num"), spec.get("step"), spec.get("scale", "linear")
    bad = []
    for key, value in (("start", start), ("stop", stop)):
        if value is None:
            bad.append(f"{where}: a range needs '{key}'")
        elif not _is_number(value) or not math.isfinite(value):
            bad.append(f"{where}.{key} = {value!r}: must be a finite number")
    if (num is None) == (step is None):
        bad.append(f"{where}: a range needs exactly one of 'num' (number of values) or "
                   "'step' (spacing)")
    if num is not None and (not isinstance(num, int) or isinstance(num, bool) or num < 1):
        bad.append(f"{where}.num = {num!r}: must be a whole number >= 1")
    if step is not None and (not _is_number(step) or not math.isfinite(step) or step <= 0):
        bad.append(f"{where}.step = {step!r}: must be a positive finite number")
    if scale not in ("linear", "log"):
        bad.append(f"{where}.scale = {scale!r}: choose 'linear' or 'log'")
    if kind not in ("real", "integer"):
        bad.append(f"{where}: {name} is a {kind} parameter; give its values as a list")
    if bad:
        problems.extend(bad)
        return []
    if stop < start:
        problems.append(f"{where}: stop = {stop!r} is below start = {start!r}; give start <= stop")
        return []
    if num is not None and num > 1 and start == stop:
        problems.append(f"{where}: start = stop = {start!r} gives the same value {num} times; "
                        "use [fixed] for one value")
        return []
    if scale == "log":
        if start <= 0:
            problems.append(f"{where}: a log range needs start > 0 (got {start!r})")
            return []
        if step is not None:
            problems.append(f"{where}: a log range takes 'num', not 'step'")
            return []
        values = np.geomspace(start, stop, num)
    elif num is not None:
        values = np.linspace(start, stop, num)
    else:
        count = math.floor((stop - start) / step * (1 + 1e-12) + 1e-9) + 1
        if count > 1_000_000:
            problems.append(f"{where}: {count} values; that is too many for one axis")
            return []
        values = [start + k * step for k in range(count)]  # not accumulated
    # 12 significant digits: 0.05 steps give 0.15, not 0.15000000000000002
    out = [float(f"{float(v):.12g}") for v in values]
    if num is not None:
        out[0], out[-1] = float(start), float(stop)  # the given ends exactly
    if kind == "integer":
        if any(v != round(v) for v in out):
            problems.append(f"{where}: {name} is an integer parameter but the range gives "
                            f"{out[:6]}; choose start/stop/num so the values are whole numbers")
            return []
        out = [round(v) for v in out]
    return out


def _random_values(name: str, spec: dict[str, Any], kind: str, where: str,
                   problems: list[str]) -> list[Any]:
    import numpy as np

    dist = spec.get("distribution")
    if dist not in RANDOM_KEYS:
        problems.append(f"{where}.distribution = {dist!r}: choose one of "
                        f"{', '.join(map(repr, RANDOM_KEYS))}")
        return []
    allowed = {"distribution", "num", "seed", *RANDOM_KEYS[dist]}
    bad = [f"{where}: unknown key {k!r} for distribution {dist!r}{_close(k, allowed)} "
           f"(accepted: {', '.join(sorted(allowed))})" for k in spec if k not in allowed]
    for key in ("num", "seed", *RANDOM_KEYS[dist]):
        if key not in spec:
            hint = " (the seed makes the run list reproducible)" if key == "seed" else ""
            bad.append(f"{where}: distribution {dist!r} needs '{key}'{hint}")
    num, seed = spec.get("num"), spec.get("seed")
    if num is not None and (not isinstance(num, int) or isinstance(num, bool) or num < 1):
        bad.append(f"{where}.num = {num!r}: must be a whole number >= 1")
    if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool) or seed < 0):
        bad.append(f"{where}.seed = {seed!r}: must be a whole number >= 0")
    if bad:
        problems.extend(bad)
        return []
    rng = np.random.default_rng(seed)
    if dist == "choice":
        choices = spec["choices"]
        if not isinstance(choices, list) or not choices:
            problems.append(f"{where}.choices: must be a non-empty list of values")
            return []
        picks = rng.integers(0, len(choices), size=num)
        return [choices[int(i)] for i in picks]
    a_key, b_key = RANDOM_KEYS[dist]
    a, b = spec[a_key], spec[b_key]
    for key, value in ((a_key, a), (b_key, b)):
        if not _is_number(value) or not math.isfinite(value):
            problems.append(f"{where}.{key} = {value!r}: must be a finite number")
            return []
    if kind not in ("real", "integer"):
        problems.append(f"{where}: {name} is a {kind} parameter; use distribution = "
                        "'choice' with choices = [...]")
        return []
    if dist == "uniform":
        if not a < b:
            problems.append(f"{where}: uniform needs low < high (got low = {a!r}, high = {b!r})")
            return []
        if kind == "integer":
            problems.append(f"{where}: {name} is an integer parameter; use distribution = "
                            "'integer'")
            return []
        return [float(v) for v in rng.uniform(a, b, size=num)]
    if dist == "normal":
        if not b > 0:
            problems.append(f"{where}: normal needs std > 0 (got {b!r})")
            return []
        if kind == "integer":
            problems.append(f"{where}: {name} is an integer parameter; use distribution = "
                            "'integer'")
            return []
        return [float(v) for v in rng.normal(a, b, size=num)]
    # integer, inclusive bounds
    if not (isinstance(a, int) and isinstance(b, int)) or a > b:
        problems.append(f"{where}: integer needs whole numbers low <= high (got low = {a!r}, "
                        f"high = {b!r}); both bounds are inclusive")
        return []
    values = [int(v) for v in rng.integers(a, b, size=num, endpoint=True)]
    return values if kind == "integer" else [float(v) for v in values]


def _axis(name: str, spec: Any, catalog: _Catalog, where: str,
          problems: list[str]) -> Axis | None:
    kind = catalog.kind(name)
    if isinstance(spec, list):
        raw, how = spec, "values"
    elif isinstance(spec, dict):
        keys = set(spec)
        if "values" in keys:
            extra = sorted(keys - {"values"})
            if extra:
                problems.append(f"{where}: 'values' cannot be combined with {extra}")
                return None
            raw, how = spec["values"], "values"
            if not isinstance(raw, list):
                problems.append(f"{where}.values: must be a list, found {_type_name(raw)}")
                return None
        elif "distribution" in keys:
            before = len(problems)
            raw, how = _random_values(name, spec, kind, where, problems), "random"
            if len(problems) > before:
                return None
        elif keys & {"start", "stop"}:
            unknown = sorted(keys - set(RANGE_KEYS))
            if unknown:
                problems.append(f"{where}: unknown key(s) {unknown} in a range (accepted: "
                                f"{', '.join(RANGE_KEYS)})")
                return None
            before = len(problems)
            raw, how = _range_values(name, spec, kind, where, problems), "range"
            if len(problems) > before:
                return None
        else:
            problems.append(
                f"{where}: give a list of values, a table with 'values', a range "
                "{start, stop, num | step, scale = 'linear' | 'log'} or random samples "
                "{distribution = 'uniform' | 'normal' | 'integer' | 'choice', num, seed, ...}"
                f"; found keys {sorted(keys)}")
            return None
    else:
        problems.append(f"{where}: found {spec!r} ({_type_name(spec)}); a varied parameter "
                        "takes a list of values, a range or random samples (a single value "
                        "belongs in [fixed])")
        return None
    if not raw:
        problems.append(f"{where}: the list of values is empty")
        return None
    values, before = [], len(problems)
    for i, value in enumerate(raw):
        value, problem = catalog.check_value(name, _native(value), f"{where}[{i}]")
        if problem is not None:
            if len(problems) - before < 3:
                problems.append(problem + (" (a random sample: narrow the distribution)"
                                           if how == "random" else ""))
            continue
        values.append(value)
    if len(problems) > before:
        return None
    return Axis(name, tuple(values), how)


def load_spec(path: str | Path) -> SweepSpec:
    """Read and check a sweep spec (TOML or YAML).

    Raises
    ------
    SweepSpecError
        Listing every problem, each naming the key and what is accepted.
    """
    from components.scenario import CASES, STEP_SIZE, STOP_TIME

    path = Path(path)
    where = str(path)
    data = _read_document(path)
    problems: list[str] = []
    for key in data:
        if key not in TOP_KEYS:
            problems.append(f"unknown key {key!r}{_close(str(key), TOP_KEYS)} (accepted keys: "
                            f"{', '.join(TOP_KEYS)})")
    case = data.get("case")
    if case is None:
        problems.append(f"'case' is missing; name the base case, one of {', '.join(CASES)}")
    elif case not in CASES:
        problems.append(f"case = {case!r} is not a case{_close(str(case), CASES)}; choose "
                        f"one of {', '.join(CASES)}")
    engine = data.get("engine", "fmi")
    if engine not in ("fmi", "direct"):
        problems.append(f"engine = {engine!r}: choose 'fmi' or 'direct'")
    times = {}
    for key, default in (("stop_time", STOP_TIME), ("step_size", STEP_SIZE)):
        value = data.get(key, default)
        if not _is_number(value) or not math.isfinite(value) or value <= 0:
            problems.append(f"{key} = {value!r}: must be a positive finite number of seconds")
            value = default
        times[key] = float(value)
    flags = {}
    for key in ("save_timeseries", "compare_direct"):
        value = data.get(key, False)
        if not isinstance(value, bool):
            problems.append(f"{key} = {value!r}: must be true or false")
            value = False
        flags[key] = value
    if flags["compare_direct"] and engine == "direct":
        problems.append("compare_direct = true compares the fmi engine with the direct "
                        "engine; it needs engine = 'fmi'")
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            problems.append(f"{key} = {data[key]!r}: must be a string")

    catalog = _Catalog()
    fixed: dict[str, Any] = {}
    for name, value in _flatten(data.get("fixed"), "fixed", problems).items():
        key = f"fixed.{name!r}"
        problem = catalog.check_name(name, key)
        if problem is not None:
            problems.append(problem)
            continue
        if isinstance(value, list | dict):
            problems.append(f"{key}: a fixed parameter takes one value, found "
                            f"{_type_name(value)} (varied parameters go in [parameters])")
            continue
        value, problem = catalog.check_value(name, value, key)
        if problem is not None:
            problems.append(problem)
        else:
            fixed[name] = value

    axes: list[Axis] = []
    params = _flatten(data.get("parameters"), "parameters", problems)
    if not params and "parameters" in data and not problems:
        problems.append("[parameters] is empty; vary at least one parameter")
    elif "parameters" not in data:
        problems.append("[parameters] is missing; name the parameters to vary, e.g. "
                        "\"observer.kg3\" = [1.0, 2.5]")
    for name, spec in params.items():
        key = f"parameters.{name!r}"
        problem = catalog.check_name(name, key)
        if problem is not None:
            problems.append(problem)
            continue
        if name in fixed:
            problems.append(f"{key}: {name} is also in [fixed]; keep it in one place")
            continue
        axis = _axis(name, spec, catalog, key, problems)
        if axis is not None:
            axes.append(axis)

    groups = _groups(data, [a.name for a in axes], set(params), problems)
    if not problems:
        lengths = {a.name: len(a.values) for a in axes}
        for group in groups:
            sizes = {lengths[n] for n in group}
            if len(sizes) > 1:
                problems.append("zipped parameters must have the same number of values: "
                                + ", ".join(f"{n} has {lengths[n]}" for n in group))
    if problems:
        raise SweepSpecError(where, problems)
    return SweepSpec(
        path=where, name=str(data.get("name", path.stem)), case=case, engine=engine,
        stop_time=times["stop_time"], step_size=times["step_size"], fixed=fixed,
        axes=tuple(axes), groups=groups, save_timeseries=flags["save_timeseries"],
        compare_direct=flags["compare_direct"], description=str(data.get("description", "")),
    )


def _groups(data: Mapping[str, Any], names: list[str], declared: set[str],
            problems: list[str]) -> tuple[tuple[str, ...], ...]:
    """The combination: groups of zipped axes, producted in the order of the parameters."""
    combine = data.get("combine", "product")
    if combine not in ("product", "zip"):
        problems.append(f"combine = {combine!r}: choose 'product' (grid) or 'zip' "
                        "(parameters side by side)")
        return ()
    zipped = data.get("zip", [])
    if combine == "zip":
        if zipped:
            problems.append("'zip' groups are for combine = 'product'; with combine = 'zip' "
                            "every parameter is zipped already")
        return (tuple(names),) if names else ()
    if not isinstance(zipped, list) or not all(isinstance(g, list) for g in zipped):
        problems.append("zip must be a list of lists of parameter names, e.g. "
                        "zip = [[\"observer.kg3\", \"observer.kg4\"]]")
        return ()
    seen: dict[str, int] = {}
    for i, group in enumerate(zipped):
        if len(group) < 2:
            problems.append(f"zip[{i}] = {group!r}: a zip group needs two or more parameters")
        for name in group:
            if name not in declared:
                problems.append(f"zip[{i}]: {name!r} is not in [parameters]"
                                f"{_close(str(name), declared)}")
            elif name in seen:
                problems.append(f"zip[{i}]: {name!r} is already in zip[{seen[name]}]")
            else:
                seen[name] = i
    if problems:
        return ()
    out, done = [], set()
    for name in names:
        if name in done:
            continue
        group = next((tuple(n for n in names if n in g) for g in zipped if name in g), (name,))
        out.append(group)
        done.update(group)
    return tuple(out)


# ---------------------------------------------------------------------------------------
# the run list
# ---------------------------------------------------------------------------------------


def run_list(spec: SweepSpec) -> list[Run]:
    """Every run of the spec, in a deterministic order (no checks beyond the spec's)."""
    axes = {a.name: a for a in spec.axes}
    blocks = []
    for group in spec.groups:
        columns = [axes[n].values for n in group]
        blocks.append([dict(zip(group, row, strict=True))
                       for row in zip(*columns, strict=True)])
    combos = [dict(kv for part in parts for kv in part.items()) for parts in product(*blocks)]
    width = max(4, len(str(max(len(combos) - 1, 0))))
    # the columns in the spec's order, whatever the grouping
    return [Run(f"r{i:0{width}d}", i, {n: c[n] for n in spec.parameters})
            for i, c in enumerate(combos)]


def run_settings(spec: SweepSpec, run: Run) -> dict[str, Any]:
    """Overrides per component, stop time, step size and fault of one run."""
    values = {**spec.fixed, **run.values}
    overrides: dict[str, dict[str, Any]] = {}
    for name, value in values.items():
        comp, _, param = name.partition(".")
        if comp not in SPECIAL:
            overrides.setdefault(comp, {})[param] = value
    return {
        "overrides": overrides,
        "stop_time": float(values.get("master.stop_time", spec.stop_time)),
        "step_size": float(values.get("master.step_size", spec.step_size)),
        "fault": values.get("debug.fault", "none"),
    }


def plan_runs(spec: SweepSpec, limit: int | None = None) -> list[Run]:
    """The run list, with every run's parameter set and time grid checked.

    Raises
    ------
    SweepSpecError
        Naming the runs (and their parameter values) that cannot run.
    """
    from components.scenario import BLOCKS, CASES, T0

    from .direct import check_time_grid
    from .master import step_count

    runs = run_list(spec)
    if limit is not None:
        runs = runs[:limit]
    problems: dict[str, list[str]] = {}
    grids: dict[tuple[float, float], str | None] = {}
    for run in runs:
        settings = run_settings(spec, run)
        grid = (settings["stop_time"], settings["step_size"])
        if grid not in grids:
            try:
                check_time_grid(T0, *grid)
                step_count(T0, *grid)
                grids[grid] = None
            except ValueError as exc:
                grids[grid] = f"stop time {grid[0]!r} s, step size {grid[1]!r} s: {exc}"
        msgs = [grids[grid]] if grids[grid] else []
        merged = CASES[spec.case].block_parameters(settings["overrides"])
        for comp in settings["overrides"]:
            try:
                BLOCKS[comp].check_parameters(merged[comp])
            except ValueError as exc:
                msgs.append(str(exc))
        for msg in msgs:
            problems.setdefault(msg, []).append(run.run_id)
    if problems:
        lines = []
        for msg, ids in list(problems.items())[:8]:
            first = next(r for r in runs if r.run_id == ids[0])
            shown = ", ".join(f"{k}={v!r}" for k, v in first.values.items())
            lines.append(f"{len(ids)} run(s) ({', '.join(ids[:4])}{', ...' if len(ids) > 4 else ''}"
                         f"; e.g. {ids[0]}: {shown}) cannot run: {msg}")
        raise SweepSpecError(spec.path, lines)
    return runs


def make_task(spec: SweepSpec, run: Run, engine: str, ssp: str | Path | None,
              out_dir: Path | None = None) -> dict[str, Any]:
    """The task :func:`execute_run` takes for ``run`` (``out_dir``: for saved time series)."""
    ts = None
    if spec.save_timeseries and out_dir is not None:
        ts = str((Path(out_dir) / "runs" / run.run_id / "timeseries.csv").resolve())
    return {"run_id": run.run_id, "index": run.index, "case": spec.case, "engine": engine,
            "ssp": str(ssp) if ssp else None, "compare_direct": spec.compare_direct,
            "timeseries": ts, **run_settings(spec, run)}


def plan_digest(spec: SweepSpec, runs: Sequence[Run], engine: str) -> str:
    """Identifies the run list (what ``--resume`` checks against ``sweep.json``)."""
    payload = {
        "case": spec.case, "engine": engine, "stop_time": spec.stop_time,
        "step_size": spec.step_size, "fixed": spec.fixed,
        "compare_direct": spec.compare_direct,
        "runs": [[r.run_id, r.values] for r in runs],
    }
    text = json.dumps(payload, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


# ---------------------------------------------------------------------------------------
# metrics and the CSV
# ---------------------------------------------------------------------------------------

_METRICS: list[str] | None = None


def metric_names() -> list[str]:
    """The keys of :func:`components.metrics.compute_metrics`, in its order."""
    global _METRICS
    if _METRICS is None:
        import numpy as np

        from components.metrics import compute_metrics
        from components.scenario import CASES

        from .direct import build_blocks, recorded_columns

        cols = recorded_columns(build_blocks(CASES["abc-ssmo"]))
        n = 31
        series = {"time": np.linspace(0.0, 30.0, n)}
        series.update({name: np.zeros(n) for name, _ in cols})
        with np.errstate(all="ignore"):
            _METRICS = list(compute_metrics(series))
    return list(_METRICS)


def csv_columns(spec: SweepSpec) -> list[str]:
    metrics = [*metric_names(), *EXTRA_METRICS]
    if spec.compare_direct:
        metrics += DIRECT_METRICS
    return ["run_id", *spec.parameters, *metrics, *STATUS_COLUMNS]


def format_value(value: Any) -> str:
    """CSV text of a parameter or metric value (floats round-trip exactly)."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def parse_value(text: str) -> Any:
    """Inverse of :func:`format_value` for numbers and booleans (else the text)."""
    if text in ("true", "false"):
        return text == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def read_rows(path: Path) -> tuple[list[str], dict[str, dict[str, str]]]:
    """Header and the last row of every run id of a ``sweep.csv``."""
    with open(path, encoding="utf-8", newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if not header:
            return [], {}
        rows: dict[str, dict[str, str]] = {}
        for fields in reader:
            if len(fields) != len(header):
                continue  # a row cut short by a crash while writing: the run is redone
            row = dict(zip(header, fields, strict=True))
            rows[row["run_id"]] = row
    return header, rows


class _CsvSink:
    def __init__(self, path: Path, columns: list[str], append: bool) -> None:
        self.columns = columns
        new = not (append and path.is_file() and path.stat().st_size > 0)
        if not new:
            with open(path, "rb") as f:  # finish a line cut short by a crash
                f.seek(-1, os.SEEK_END)
                if f.read(1) != b"\n":
                    with open(path, "a", encoding="utf-8") as g:
                        g.write("\n")
        self._file = open(path, "w" if new else "a", encoding="utf-8", newline="")  # noqa: SIM115
        self._writer = csv.writer(self._file, lineterminator="\n")
        if new:
            self._writer.writerow(columns)
            self._file.flush()

    def write(self, row: Mapping[str, Any]) -> None:
        self._writer.writerow([format_value(row.get(c)) for c in self.columns])
        self._file.flush()

    def close(self) -> None:
        self._file.close()

