"""``trackcosim sweep``: parameter sweeps of one case, run on Dask.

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
every run's parameter set and time grid, and (fmi engine) the FMUs' parameters.

Execution: a ``distributed.LocalCluster`` of worker processes (``--workers N``, default:
the cores; one thread each, since Python FMUs hold the GIL), or an existing cluster
(``--scheduler ADDRESS``; its workers must see the same paths), or this process
(``--workers 0``, no Dask).  Each worker is warmed up first (FMUs extracted and
instantiated, python-control imported) and keeps the instances (:class:`FMUSlave` objects
and their :class:`Master`) in a module-level cache; between runs it calls
``Master.reset()`` (fmi2Reset), sets the run's parameters and runs again.  Instances are
rebuilt from the extracted folder only after a failure they cannot be reset from.  On our
LocalCluster a run whose worker dies is not retried (``allowed-failures`` 0) and no other
run is blamed for it (one run per worker thread at a time).  Scripts that call
:func:`run_sweep` with workers need the ``if __name__ == "__main__":`` guard (worker
processes are spawned).

Output: ``DIR/sweep.csv``, one row per run (run id, varied parameters, every metric of
:func:`components.metrics.compute_metrics`, ``steps``, status, error, wall time, CPU time,
worker), appended and flushed as runs finish; ``DIR/sweep.json`` (the spec, the run-list
digest, counts); ``DIR/<metric>_over_<x>[_<y>].png`` with ``--plot``.
A failing run (FMU error, diverging case, a worker process that dies) is recorded with
its error and the sweep goes on.  With ``--resume`` the runs already ``ok`` in
``sweep.csv`` are skipped (for a run id listed several times, the last row counts).
"""

from __future__ import annotations

import atexit
import contextlib
import csv
import dataclasses
import difflib
import hashlib
import json
import logging
import math
import os
import shutil
import sys
import tempfile
import threading
import time
import tomllib
import uuid
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import product
from pathlib import Path
from typing import Any

from .errors import TrackcosimError

log = logging.getLogger(__name__)

__all__ = [
    "CSV_NAME",
    "META_NAME",
    "Axis",
    "Run",
    "SweepOutcome",
    "SweepSpec",
    "SweepSpecError",
    "execute_run",
    "load_spec",
    "make_task",
    "metric_names",
    "plan_runs",
    "plot_sweep",
    "register",
    "run_sweep",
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
FAULT_EXIT_CODE = 70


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


# ---------------------------------------------------------------------------------------
# the worker side: cached FMU instances, one run
# ---------------------------------------------------------------------------------------


@dataclass
class _Loaded:
    """One SSP variant extracted in this process: system, models, extracted FMU folders."""

    system: Any
    models: dict[str, Any]
    unzipped: dict[str, Path]
    work_dir: Path


@dataclass
class _Instance:
    """FMU instances of one system and their master, reused run after run."""

    loaded: _Loaded
    slaves: dict[str, Any]
    master: Any
    columns: list[tuple[str, str]]
    runs: int = 0

    def close(self) -> None:
        for slave in self.slaves.values():
            with contextlib.suppress(Exception):
                slave.close()


_LOCK = threading.Lock()
_LOADED: dict[tuple, _Loaded] = {}
_IDLE: dict[tuple, list[_Instance]] = {}
_STATS = {"extractions": 0, "instantiations": 0, "reuses": 0}
_WORK: list[Path] = []


def _work_root() -> Path:
    if not _WORK:
        base = None
        try:
            from distributed import get_worker

            base = Path(get_worker().local_directory)
        except (ImportError, ValueError, AttributeError):
            base = None
        root = Path(tempfile.mkdtemp(prefix="trackcosim-sweep-", dir=base))
        _WORK.append(root)
        atexit.register(shutil.rmtree, root, True)
    return _WORK[0]


def _ssp_key(ssp: str, case: str) -> tuple:
    path = Path(ssp).resolve()
    st = path.stat()
    return (str(path), st.st_mtime_ns, st.st_size, case)


def _load(key: tuple) -> _Loaded:
    from .fmu import read_model
    from .ssp import read_ssp, safe_extract

    loaded = _LOADED.get(key)
    if loaded is not None:
        return loaded
    ssp, _, _, case = key
    for old in [k for k in _LOADED if k[0] == ssp and k[3] == case]:  # the SSP was rebuilt
        for inst in _IDLE.pop(old, []):
            inst.close()
        del _LOADED[old]  # its folder goes with the process's work folder
    work = Path(tempfile.mkdtemp(prefix=f"{case}-", dir=_work_root()))
    system = read_ssp(ssp, variant=case, extract_dir=work / "ssp")
    models, unzipped, by_file = {}, {}, {}
    for name, comp in system.components.items():
        source = Path(comp.source).resolve()
        if source not in by_file:
            dest = work / "fmus" / f"{len(by_file)}_{source.stem}"
            by_file[source] = (read_model(source), safe_extract(source, dest))
        models[name], unzipped[name] = by_file[source]
    _STATS["extractions"] += 1
    loaded = _Loaded(system, models, unzipped, work)
    _LOADED[key] = loaded
    return loaded


def _new_instance(loaded: _Loaded) -> _Instance:
    from .fmu import FMUSlave
    from .master import Master, recorded_columns

    slaves = {}
    try:
        for name, comp in loaded.system.components.items():
            slaves[name] = FMUSlave(name, comp.source, unzipdir=loaded.unzipped[name],
                                    model=loaded.models[name])
        columns = recorded_columns(loaded.system, loaded.models, None)
        master = Master(loaded.system, slaves, loaded.models, recorders=[_NullRecorder(columns)])
    except Exception:
        for slave in slaves.values():
            slave.close()
        raise
    _STATS["instantiations"] += 1
    return _Instance(loaded, slaves, master, columns)


@contextlib.contextmanager
def _checkout(ssp: str, case: str):
    """An instance of the system, reset and ready; returned to the cache if still usable."""
    key = _ssp_key(ssp, case)
    with _LOCK:
        loaded = _load(key)
        idle = _IDLE.setdefault(key, [])
        inst = idle.pop() if idle else None
    if inst is not None:
        try:
            inst.master.reset()  # fmi2Reset: back to instantiated, parameters at start values
            _STATS["reuses"] += 1
        except Exception as exc:
            log.info("reset failed (%s); instantiating again", exc)
            inst.close()
            inst = None
    if inst is None:
        inst = _new_instance(loaded)
    ok = False
    try:
        yield inst
        ok = True
    finally:
        fatal = any(getattr(s, "_fatal", False) for s in inst.slaves.values())
        if fatal:
            inst.close()  # the FMU is unusable after fmi2Fatal: instantiate anew next time
        else:
            with _LOCK:
                _IDLE.setdefault(key, []).append(inst)
        if not ok:
            log.debug("run failed; instance %s", "dropped" if fatal else "kept for reset")


class _NullRecorder:
    def __init__(self, columns: list[tuple[str, str]]) -> None:
        self.columns = list(columns)

    def record(self, t: float, values: Sequence[float]) -> None:
        pass

    def close(self) -> None:
        pass


class _ListRecorder:
    """Rows in memory as plain lists (fast); series() turns them into arrays."""

    def __init__(self, columns: list[tuple[str, str]]) -> None:
        self.columns = list(columns)
        self.rows: list[list[float]] = []

    def record(self, t: float, values: Sequence[float]) -> None:
        self.rows.append([t, *values])

    def close(self) -> None:
        pass

    def series(self) -> dict[str, Any]:
        import numpy as np

        data = np.array(self.rows, dtype=float).reshape(len(self.rows), len(self.columns) + 1)
        out = {"time": data[:, 0]}
        out.update({name: data[:, i + 1] for i, (name, _) in enumerate(self.columns)})
        return out


def _run_fmi(task: Mapping[str, Any], csv_path: str | None) -> tuple[_ListRecorder, int]:
    from .recording import CsvRecorder

    with _checkout(task["ssp"], task["case"]) as inst:
        base = inst.loaded.system
        components = {
            name: dataclasses.replace(
                comp, parameters={**comp.parameters, **task["overrides"].get(name, {})})
            for name, comp in base.components.items()
        }
        # The master sets system.components[name].parameters after fmi2SetupExperiment,
        # before fmi2EnterInitializationMode: give it this run's parameter set.
        inst.master.system = dataclasses.replace(base, components=components)
        memory = _ListRecorder(inst.columns)
        recorders: list[Any] = [memory]
        if csv_path:
            recorders.append(CsvRecorder(csv_path, inst.columns))
        try:
            result = inst.master.run(stop_time=task["stop_time"], step_size=task["step_size"],
                                     recorders=recorders)
        finally:
            for rec in recorders[1:]:
                rec.close()
            with contextlib.suppress(Exception):
                inst.master.terminate()
            inst.master.system = base
            inst.master.recorders = [_NullRecorder(inst.columns)]  # let go of the rows
        inst.runs += 1
    return memory, result.steps


def _run_direct(task: Mapping[str, Any], csv_path: str | None) -> tuple[_ListRecorder, int]:
    from components.scenario import CASES

    from .direct import simulate
    from .recording import CsvRecorder

    holder: dict[str, Any] = {}

    def start(columns: list[tuple[str, str]]) -> None:
        holder["memory"] = _ListRecorder(columns)
        if csv_path:
            holder["csv"] = CsvRecorder(csv_path, columns)

    def record(t: float, values: Sequence[float]) -> None:
        holder["memory"].record(t, values)
        if "csv" in holder:
            holder["csv"].record(t, values)

    try:
        result = simulate(CASES[task["case"]], record, overrides=task["overrides"],
                          stop_time=task["stop_time"], step_size=task["step_size"],
                          on_start=start)
    finally:
        if "csv" in holder:
            holder["csv"].close()
    return holder["memory"], result.steps


def _worker_name() -> tuple[str, bool]:
    try:
        from distributed import get_worker

        worker = get_worker()
        return f"{worker.name}:{os.getpid()}", True
    except (ImportError, ValueError, AttributeError):
        return f"local:{os.getpid()}", False


def _quiet_logs() -> None:
    """In a worker: FMU and master errors are returned in the row, not printed."""
    for name in ("orchestrator", "trackcosim", "components"):
        logger = logging.getLogger(name)
        if not any(isinstance(h, logging.NullHandler) for h in logger.handlers):
            logger.addHandler(logging.NullHandler())
            logger.propagate = False


def _max_abs_diff(a: _ListRecorder, b: _ListRecorder) -> float:
    import numpy as np

    sa, sb = a.series(), b.series()
    common = [n for n in sa if n in sb]
    if len(sa["time"]) != len(sb["time"]) or not common:
        return math.inf
    worst = 0.0
    for name in common:
        x, y = sa[name], sb[name]
        both_nan = np.isnan(x) & np.isnan(y)
        diff = np.where(both_nan, 0.0, np.abs(x - y))
        worst = max(worst, float(np.max(diff)) if diff.size else 0.0)
    return worst


def execute_run(task: Mapping[str, Any]) -> dict[str, Any]:
    """Run one sweep run (in a Dask worker or in process); never raises for a failed run.

    ``task``: ``run_id``, ``case``, ``engine`` ("fmi"/"direct"), ``ssp`` (fmi), ``overrides``
    (component -> parameter -> value), ``stop_time``, ``step_size``, ``compare_direct``,
    ``timeseries`` (a CSV path or None), ``fault``.

    Returns the row: ``run_id``, ``status`` ("ok"/"failed"), ``error``, ``wall_time_s``,
    ``cpu_time_s`` (CPU time of the thread that ran it), ``worker``, ``steps`` and every
    metric.
    """
    from components.metrics import compute_metrics

    worker, in_worker = _worker_name()
    if in_worker:
        _quiet_logs()
    start, cpu = time.perf_counter(), time.thread_time()
    row: dict[str, Any] = {"run_id": task["run_id"], "worker": worker}
    try:
        fault = task.get("fault", "none")
        if fault == "exit":
            if in_worker:
                os._exit(FAULT_EXIT_CODE)  # the test hook: the worker process dies
            raise RuntimeError("debug.fault = 'exit' ends the worker process; this run is "
                               "in the client process, so it fails instead")
        if fault == "raise":
            raise RuntimeError("debug.fault = 'raise': this run fails on purpose")
        runner = _run_fmi if task["engine"] == "fmi" else _run_direct
        memory, steps = runner(task, task.get("timeseries"))
        import numpy as np

        with np.errstate(all="ignore"):
            metrics = compute_metrics(memory.series())
        row.update(metrics)
        row["steps"] = steps
        if task.get("compare_direct"):
            t_direct = time.perf_counter()
            direct, _ = _run_direct({**task, "engine": "direct"}, None)
            row["direct_wall_time_s"] = time.perf_counter() - t_direct
            row["max_abs_diff_vs_direct"] = _max_abs_diff(memory, direct)
        row.update(status="ok", error="")
    except Exception as exc:
        text = " ".join(f"{type(exc).__name__}: {exc}".split())
        row.update(status="failed", error=text)
    row["wall_time_s"] = time.perf_counter() - start
    row["cpu_time_s"] = time.thread_time() - cpu  # well below wall time: the core is shared
    return row


def warm_up(ssp: str | None, case: str, engine: str, overrides=None,
            compare_direct: bool = False) -> dict[str, Any]:
    """Prepare this process for runs: extract and instantiate the FMUs, import what the
    first step imports (python-control in the observer), with one short run."""
    from components.scenario import STEP_SIZE

    start = time.perf_counter()
    task = {"run_id": "warm-up", "case": case, "engine": engine, "ssp": ssp,
            "overrides": overrides or {}, "stop_time": 2 * STEP_SIZE, "step_size": STEP_SIZE,
            "compare_direct": compare_direct, "timeseries": None, "fault": "none"}
    row = execute_run(task)
    return {"worker": row["worker"], "status": row["status"], "error": row["error"],
            "wall_time_s": time.perf_counter() - start, "stats": dict(_STATS)}


def worker_stats() -> dict[str, int]:
    """Counters of this process's cache (extractions, instantiations, reuses)."""
    return dict(_STATS)


def clear_cache() -> None:
    """Free every cached FMU instance of this process."""
    with _LOCK:
        for insts in _IDLE.values():
            for inst in insts:
                inst.close()
        _IDLE.clear()


# ---------------------------------------------------------------------------------------
# the client side
# ---------------------------------------------------------------------------------------


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` did."""

    out_dir: Path
    csv_path: Path
    total: int
    skipped: int
    ok: int
    failed: int
    wall_time_s: float
    startup_s: float
    runs_time_s: float
    workers: int
    run_wall_times: list[float] = field(default_factory=list)
    plots: list[Path] = field(default_factory=list)

    @property
    def runs_per_s(self) -> float:
        """Throughput of the runs done now, from first submission to last result."""
        done = self.ok + self.failed
        return done / self.runs_time_s if self.runs_time_s > 0 else math.nan


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _check_fmu_parameters(spec: SweepSpec, ssp: Path) -> None:
    """Every set parameter exists in the FMUs of the SSP variant (fmi engine)."""
    from .fmu import read_model
    from .ssp import read_ssp

    work = Path(tempfile.mkdtemp(prefix="trackcosim-sweep-check-"))
    try:
        system = read_ssp(ssp, variant=spec.case, extract_dir=work)
        problems = []
        names = [*spec.fixed, *spec.parameters]
        models = {}
        for name in names:
            comp, _, param = name.partition(".")
            if comp in SPECIAL:
                continue
            if comp not in system.components:
                problems.append(f"{name}: the system {ssp} has no component {comp!r} "
                                f"(components: {', '.join(system.components)})")
                continue
            if comp not in models:
                models[comp] = read_model(system.components[comp].source)
            var = models[comp].variables.get(param)
            if var is None or var.causality != "parameter":
                problems.append(f"{name}: the FMU of {comp} "
                                f"({Path(system.components[comp].source).name}) has no "
                                f"parameter {param!r}{_close(param, models[comp].parameters)}")
        if problems:
            raise SweepSpecError(spec.path, problems)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _prepare_out(spec: SweepSpec, runs: list[Run], out_dir: Path, resume: bool,
                 engine: str, digest: str) -> tuple[list[Run], int]:
    """Check ``out_dir`` against the plan; return the runs to do and how many are done."""
    csv_path, meta_path = out_dir / CSV_NAME, out_dir / META_NAME
    where = str(csv_path)
    exists = csv_path.is_file() and csv_path.stat().st_size > 0
    if exists and not resume:
        raise SweepSpecError(where, "the file exists; add --resume to complete that sweep, "
                                    "or choose another --out (or remove the file)")
    if not (exists and resume):
        return runs, 0
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except ValueError:
            meta = {}
        old = meta.get("digest")
        if old is not None and old != digest:
            raise SweepSpecError(where, "--resume: the sweep in this folder was started "
                                        f"from another run list (spec {meta.get('spec')}, "
                                        f"engine {meta.get('engine')}); resume it with the same "
                                        "spec and options, or choose another --out")
    header, rows = read_rows(csv_path)
    wanted = csv_columns(spec)
    if header != wanted:
        raise SweepSpecError(where, f"--resume: its columns {header[:4]}... differ from this "
                                    f"sweep's {wanted[:4]}...; choose another --out")
    by_id = {r.run_id: r for r in runs}
    done = set()
    for run_id, row in rows.items():
        run = by_id.get(run_id)
        if run is None:
            continue
        if any(row[name] != format_value(run.values[name]) for name in spec.parameters):
            raise SweepSpecError(where, f"--resume: run {run_id} has other parameter values "
                                        "than this spec gives it; choose another --out")
        if row["status"] == "ok":
            done.add(run_id)
    return [r for r in runs if r.run_id not in done], len(done)


def _write_meta(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2, default=repr) + "\n")
    tmp.replace(path)


class _InProcess:
    """Runs the tasks one after the other in this process (``--workers 0``)."""

    def __init__(self) -> None:
        self.n_workers = 1

    def results(self, tasks: list[dict[str, Any]]):
        for task in tasks:
            yield task, execute_run(task)

    def warm(self, ssp, case, engine, overrides) -> list[dict[str, Any]]:
        return [warm_up(ssp, case, engine, overrides)]

    def close(self) -> None:
        clear_cache()


class _DaskPool:
    """A LocalCluster of worker processes, or a client of an existing scheduler."""

    def __init__(self, workers: int | None, scheduler: str | None) -> None:
        import dask
        from distributed import Client, LocalCluster

        self.cluster = None
        if scheduler:
            try:
                self.client = Client(scheduler, timeout="20s")
            except OSError as exc:
                raise TrackcosimError(f"--scheduler {scheduler}: cannot connect ({exc}); give "
                                      "the address of a running dask scheduler, e.g. "
                                      "tcp://host:8786") from None
        else:
            if not logging.getLogger().isEnabledFor(logging.INFO):
                # worker deaths are recorded in sweep.csv; keep the scheduler's and the
                # nannies' reports of them (in this process) off the progress bar
                logging.getLogger("distributed").setLevel(logging.CRITICAL)
            # allowed-failures 0: a run whose worker dies is recorded as failed at once (a
            # deterministic crash would otherwise kill 4 workers in a row).
            # No statistical profiler in the workers: it samples the running thread's
            # stack every 10 ms, which costs a pure-Python run several per cent.
            # Saturation 1.0: one queued run per worker thread at a time (see results()).
            with dask.config.set({"distributed.scheduler.allowed-failures": 0,
                                  "distributed.scheduler.worker-saturation": 1.0,
                                  "distributed.worker.profile.enabled": False}):
                self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                            processes=True, host="127.0.0.1",
                                            dashboard_address=None,
                                            scheduler_kwargs={"dashboard": False,
                                                              "dashboard_address": ":0"},
                                            silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
        self.n_workers = len(self.client.scheduler_info(n_workers=-1)["workers"]) or 1
        self.token = uuid.uuid4().hex[:8]

    def warm(self, ssp, case, engine, overrides) -> list[dict[str, Any]]:
        addresses = list(self.client.scheduler_info(n_workers=-1)["workers"])
        futures = [self.client.submit(warm_up, ssp, case, engine, overrides, workers=[a],
                                      allow_other_workers=False, pure=False,
                                      key=f"trackcosim-warm-up-{self.token}-{i}")
                   for i, a in enumerate(addresses)]
        return self.client.gather(futures)

    def _slots(self) -> int:
        try:
            return max(1, sum(self.client.nthreads().values()))
        except Exception:  # the scheduler is busy or restarting a worker: one at a time
            return 1

    def results(self, tasks: list[dict[str, Any]]):
        """Yield (task, row) as runs finish.

        A dying worker must take down only the run it was running.  With more runs than
        twice the worker threads, every run is submitted at once: the runs form one task
        group, which the scheduler queues on its side and hands out one per worker thread
        as threads free up (worker-saturation 1.0 on our LocalCluster).  With fewer runs the
        scheduler would place them all on workers at once, so then at most one run per
        worker thread is in flight and the next one is submitted as one finishes.
        """
        from distributed import as_completed

        pending = list(reversed(tasks))
        running: dict[Any, tuple[Any, dict[str, Any]]] = {}
        done = as_completed(with_results=True, raise_errors=False)

        def submit(n: int) -> None:
            while pending and len(running) < n:
                task = pending.pop()
                fut = self.client.submit(execute_run, task, pure=False,
                                         key=(f"trackcosim-run-{self.token}", task["index"]))
                running[fut.key] = (fut, task)
                done.add(fut)

        slots = self._slots()
        if len(tasks) > 2 * slots:
            slots = len(tasks)
        submit(slots)
        try:
            for fut, result in done:
                _, task = running.pop(fut.key)
                if not isinstance(result, dict) and slots < len(tasks):
                    # workers come and go (a dead one is restarted by its nanny)
                    slots = self._slots()
                submit(slots)
                if isinstance(result, dict):
                    row = result
                else:
                    # raise_errors=False gives the exception as sys.exc_info()
                    exc = result[1] if isinstance(result, tuple) and len(result) == 3 else result
                    if type(exc).__name__ == "KilledWorker":
                        worker = getattr(getattr(exc, "last_worker", None), "address", "?")
                        text = (f"the worker process ({worker}) died while running this run "
                                "(dask KilledWorker)")
                    else:
                        text = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
                    row = {"run_id": task["run_id"], "status": "failed", "error": text,
                           "worker": "", "wall_time_s": math.nan}
                fut.release()
                yield task, row
        finally:
            if running:
                with contextlib.suppress(Exception):
                    self.client.cancel([fut for fut, _ in running.values()])

    def close(self) -> None:
        with contextlib.suppress(Exception):
            if self.cluster is None:
                self.client.run(clear_cache)
        with contextlib.suppress(Exception):
            self.client.close()
        if self.cluster is not None:
            with contextlib.suppress(Exception):
                self.cluster.close()


def run_sweep(
    spec: SweepSpec,
    out_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    engine: str | None = None,
    fmus_dir: str | Path = Path("build/fmus"),
    ssp: str | Path | None = None,
    limit: int | None = None,
    progress: bool = True,
    plots: Sequence[tuple[str, str, str | None]] = (),
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> SweepOutcome:
    """Run a sweep; see the module docstring.

    Parameters
    ----------
    spec : SweepSpec
        From :func:`load_spec`.
    out_dir : path
        Where ``sweep.csv``, ``sweep.json`` (and plots, run time series) go.
    workers : int, optional
        Worker processes of the LocalCluster (default: the cores); 0 runs in this process.
    scheduler : str, optional
        Address of an existing Dask scheduler instead of a LocalCluster.
    resume : bool
        Skip the runs already ``ok`` in ``out_dir/sweep.csv``.
    engine : "fmi" or "direct", optional
        Overrides the spec's engine.
    fmus_dir, ssp :
        The FMUs are built into ``fmus_dir`` if stale (``ensure_built``); ``ssp`` runs
        another SSP file instead.
    limit : int, optional
        Only the first ``limit`` runs of the list.
    plots : sequence of (metric, x, y or None)
        Plots written from ``sweep.csv`` at the end.

    Raises
    ------
    SweepSpecError
        Before any run, for a bad spec, bad plot names or an output folder that does not
        fit (``--resume``).
    """
    start = time.perf_counter()
    engine = engine or spec.engine
    if engine not in ("fmi", "direct"):
        raise SweepSpecError(spec.path, f"engine {engine!r}: choose 'fmi' or 'direct'")
    if spec.compare_direct and engine != "fmi":
        raise SweepSpecError(spec.path, "compare_direct = true needs the fmi engine "
                                        f"(got --engine {engine})")
    if limit is not None and limit < 1:
        raise SweepSpecError(spec.path, f"--limit {limit}: give a whole number >= 1")
    if workers is not None and workers < 0:
        raise SweepSpecError(spec.path, f"--workers {workers}: give a whole number >= 1 "
                                        "(0: in this process, without Dask)")
    runs = plan_runs(spec, limit)
    for metric, x, y in plots:
        check_plot_names(csv_columns(spec), spec.parameters, metric, x, y, spec.path)
    ssp_path: Path | None = None
    if engine == "fmi":
        if ssp is not None:
            ssp_path = Path(ssp).resolve()
            if not ssp_path.is_file():
                raise SweepSpecError(str(ssp_path), "file not found; give an .ssp file")
        else:
            from .fmubuild import ensure_built

            ssp_path = ensure_built(Path(fmus_dir)).resolve()
        _check_fmu_parameters(spec, ssp_path)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    digest = plan_digest(spec, runs, engine)
    todo, skipped = _prepare_out(spec, runs, out_dir, resume, engine, digest)
    csv_path = out_dir / CSV_NAME
    meta = {
        "spec": spec.path, "name": spec.name, "case": spec.case, "engine": engine,
        "description": spec.description, "parameters": spec.parameters,
        "parameter_kinds": {a.name: a.kind for a in spec.axes},
        "fixed": spec.fixed, "stop_time": spec.stop_time, "step_size": spec.step_size,
        "compare_direct": spec.compare_direct, "save_timeseries": spec.save_timeseries,
        "runs": len(runs), "digest": digest, "ssp": str(ssp_path) if ssp_path else None,
        "metrics": [c for c in csv_columns(spec)
                    if c not in ("run_id", *spec.parameters, *STATUS_COLUMNS)],
        "state": "running",
    }
    _write_meta(out_dir / META_NAME, meta)
    sink = _CsvSink(csv_path, csv_columns(spec), append=resume)
    tasks = [make_task(spec, run, engine, ssp_path, out_dir) for run in todo]
    ok = failed = 0
    wall_times: list[float] = []
    pool = None
    startup = runs_time = 0.0
    bar = None
    try:
        if tasks:
            pool = _InProcess() if workers == 0 else _DaskPool(
                workers if workers is not None else (None if scheduler else default_workers()),
                scheduler)
            fixed_overrides = run_settings(spec, Run("", 0, {}))["overrides"]
            for info in pool.warm(str(ssp_path) if ssp_path else None, spec.case, engine,
                                  fixed_overrides):
                if info["status"] != "ok":
                    log.warning("warm-up on worker %s failed: %s", info["worker"], info["error"])
            startup = time.perf_counter() - start
            log.info("sweep %s: %d runs to do on %d worker(s); start-up (checks, build, "
                     "cluster, warm-up) %.2f s", spec.name, len(tasks), pool.n_workers, startup)
            if progress:
                from tqdm import tqdm

                bar = tqdm(total=len(runs), initial=skipped, unit="run", file=sys.stderr,
                           desc=f"sweep {spec.name}", dynamic_ncols=True, mininterval=0.2)
                bar.set_postfix_str(f"ok {skipped}, failed 0", refresh=False)
            t_runs = time.perf_counter()
            values = {r.run_id: r.values for r in todo}
            for task, row in pool.results(tasks):
                row = {**values[task["run_id"]], **row}
                sink.write(row)
                if row["status"] == "ok":
                    ok += 1
                    wall_times.append(float(row["wall_time_s"]))
                else:
                    failed += 1
                if on_row is not None:
                    on_row(row)
                if bar is not None:
                    bar.set_postfix_str(f"ok {skipped + ok}, failed {failed}", refresh=False)
                    bar.update(1)
            runs_time = time.perf_counter() - t_runs
    finally:
        if bar is not None:
            bar.close()
        sink.close()
        if pool is not None:
            pool.close()
        meta.update(state="finished" if ok + failed == len(tasks) else "interrupted",
                    ok=skipped + ok, failed=failed, workers=pool.n_workers if pool else 0,
                    wall_time_s=time.perf_counter() - start)
        _write_meta(out_dir / META_NAME, meta)
    made = [plot_sweep(out_dir, metric, x, y) for metric, x, y in plots]
    return SweepOutcome(
        out_dir=out_dir, csv_path=csv_path, total=len(runs), skipped=skipped, ok=ok,
        failed=failed, wall_time_s=time.perf_counter() - start, startup_s=startup,
        runs_time_s=runs_time, workers=pool.n_workers if pool else 0,
        run_wall_times=wall_times, plots=made,
    )


# ---------------------------------------------------------------------------------------
# plots
# ---------------------------------------------------------------------------------------


def check_plot_names(columns: Sequence[str], params: Sequence[str], metric: str, x: str,
                     y: str | None, source: str) -> None:
    metrics = [c for c in columns if c not in ("run_id", *params, *STATUS_COLUMNS)]
    problems = []
    if metric not in metrics:
        problems.append(f"--plot {metric!r} is not a metric of this sweep{_close(metric, metrics)}"
                        f" (metrics: {', '.join(metrics)})")
    for opt, name in (("--x", x), ("--y", y)):
        if name is not None and name not in params:
            problems.append(f"{opt} {name!r} is not a varied parameter{_close(name, params)} "
                            f"(varied: {', '.join(params)})")
    if y is not None and y == x:
        problems.append("--x and --y name the same parameter; give two different ones")
    if problems:
        raise SweepSpecError(source, problems)


def plot_path(out_dir: Path, metric: str, x: str, y: str | None = None) -> Path:
    return Path(out_dir) / (f"{metric}_over_{x}" + (f"_{y}" if y else "") + ".png")


def _finite_mean(values: Sequence[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return sum(finite) / len(finite) if finite else math.nan


def _axis_values(values: list[Any]) -> tuple[list[Any], bool]:
    """Sorted unique values, and whether they are numeric."""
    numeric = all(_is_number(v) for v in values)
    uniq = sorted(set(values), key=(float if numeric else str))
    return uniq, numeric


def plot_sweep(out_dir: str | Path, metric: str, x: str, y: str | None = None) -> Path:
    """Plot ``metric`` over parameter ``x`` (lines, one per value of the other parameters)
    or over ``x`` and ``y`` (a heatmap, mean over the other parameters) from ``sweep.csv``.

    Returns the PNG path ``DIR/<metric>_over_<x>[_<y>].png``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out_dir = Path(out_dir)
    csv_path, meta_path = out_dir / CSV_NAME, out_dir / META_NAME
    if not csv_path.is_file() or not meta_path.is_file():
        raise SweepSpecError(str(out_dir), f"no {CSV_NAME} and {META_NAME} here; give the "
                                           "--out folder of a sweep")
    meta = json.loads(meta_path.read_text())
    params = list(meta.get("parameters", []))
    header, rows = read_rows(csv_path)
    check_plot_names(header, params, metric, x, y, str(csv_path))
    good = [r for r in rows.values() if r["status"] == "ok"]
    n_failed = sum(1 for r in rows.values() if r["status"] != "ok")
    if not good:
        raise SweepSpecError(str(csv_path), "no finished (ok) run to plot yet")
    def determined(p: str) -> bool:  # e.g. zipped with x: one value per (x, y)
        seen: dict[tuple, str] = {}
        for r in good:
            key = (r[x], r[y] if y else None)
            if seen.setdefault(key, r[p]) != r[p]:
                return False
        return True

    others = [p for p in params if p not in (x, y) and not determined(p)]
    title_note = f" ({n_failed} failed run(s) left out)" if n_failed else ""

    def val(r: Mapping[str, str], name: str) -> Any:
        return parse_value(r[name])

    fig, ax = plt.subplots(figsize=(7.5, 5.0), constrained_layout=True)
    if y is None:
        xs, numeric = _axis_values([val(r, x) for r in good])
        pos = {v: (float(v) if numeric else i) for i, v in enumerate(xs)}
        groups: dict[tuple, list[tuple[float, float]]] = {}
        for r in good:
            key = tuple(val(r, p) for p in others)
            groups.setdefault(key, []).append((pos[val(r, x)], float(r[metric])))
        # random samples of x are a cloud, not a curve
        style = "o" if meta.get("parameter_kinds", {}).get(x) == "random" else "o-"
        if len(groups) <= 10:
            for key, pts in sorted(groups.items(), key=lambda kv: str(kv[0])):
                pts.sort()
                label = ", ".join(f"{p}={format_value(v)}" for p, v in zip(others, key,
                                                                          strict=True))
                ax.plot([p for p, _ in pts], [m for _, m in pts], style, label=label or None)
            if others:
                ax.legend(fontsize=8)
        else:
            allx = [p for pts in groups.values() for p, _ in pts]
            ally = [m for pts in groups.values() for _, m in pts]
            ax.plot(allx, ally, "o", alpha=0.35, label=f"{len(good)} runs")
            means = {}
            for px, m in zip(allx, ally, strict=True):
                means.setdefault(px, []).append(m)
            mx = sorted(means)
            ax.plot(mx, [_finite_mean(means[p]) for p in mx], "k-", lw=2,
                    label=f"mean over {', '.join(others)}")
            ax.legend(fontsize=8)
        if numeric and min(xs) > 0 and max(xs) / min(xs) >= 20:
            ax.set_xscale("log")
        if not numeric:
            ax.set_xticks(range(len(xs)), [format_value(v) for v in xs])
        ax.set_xlabel(x)
        ax.set_ylabel(metric)
        ax.grid(True, alpha=0.3)
        ax.set_title(f"{metric} over {x}{title_note}", fontsize=10)
    else:
        xs, _ = _axis_values([val(r, x) for r in good])
        ys, _ = _axis_values([val(r, y) for r in good])
        ix = {v: i for i, v in enumerate(xs)}
        iy = {v: i for i, v in enumerate(ys)}
        cells: dict[tuple[int, int], list[float]] = {}
        for r in good:
            cells.setdefault((iy[val(r, y)], ix[val(r, x)]), []).append(float(r[metric]))
        grid = np.full((len(ys), len(xs)), np.nan)
        for (i, j), ms in cells.items():
            grid[i, j] = _finite_mean(ms)
        image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
        fig.colorbar(image, ax=ax, label=metric)
        ax.set_xticks(range(len(xs)), [format_value(v) for v in xs], rotation=45)
        ax.set_yticks(range(len(ys)), [format_value(v) for v in ys])
        if len(xs) * len(ys) <= 150:
            finite = grid[np.isfinite(grid)]
            mid = float(np.mean([finite.min(), finite.max()])) if finite.size else 0.0
            for i in range(len(ys)):
                for j in range(len(xs)):
                    if np.isfinite(grid[i, j]):
                        ax.text(j, i, f"{grid[i, j]:.3g}", ha="center", va="center",
                                fontsize=7, color="k" if grid[i, j] > mid else "w")
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        mean_note = f", mean over {', '.join(others)}" if others else ""
        ax.set_title(f"{metric} over {x} and {y}{mean_note}{title_note}", fontsize=10)
    path = plot_path(out_dir, metric, x, y)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------


def _add_plot_args(p) -> None:
    p.add_argument("--x", metavar="PARAM", help="varied parameter on the x axis")
    p.add_argument("--y", metavar="PARAM", help="second parameter: a heatmap")


def register(subparsers) -> None:
    """Add ``trackcosim sweep`` and ``trackcosim sweep-plot``."""
    p = subparsers.add_parser(
        "sweep", help="run a parameter sweep (TOML/YAML spec) on Dask",
        description="Run every parameter set of a sweep spec (examples in "
                    "orchestrator/sweeps/) and write DIR/sweep.csv, one row per run.")
    p.add_argument("spec", type=Path, help="the sweep spec, .toml or .yaml")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None,
                       help=f"worker processes (default: the cores, {default_workers()}); "
                            "0 runs in this process without Dask")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="use an existing Dask cluster (its workers must see the same paths)")
    p.add_argument("--resume", action="store_true",
                   help="complete the sweep in --out: skip the runs already ok")
    p.add_argument("--engine", choices=("fmi", "direct"), help="overrides the spec's engine")
    p.add_argument("--fmus", type=Path, default=Path("build/fmus"),
                   help="folder of the built FMUs and trackcosim.ssp (built if missing)")
    p.add_argument("--system", type=Path, help="run this SSP file instead of the built one")
    p.add_argument("--stop", type=float, help="overrides the spec's stop_time [s]")
    p.add_argument("--limit", type=int, help="only the first N runs of the list")
    p.add_argument("--plot", metavar="METRIC", help="plot this metric at the end (needs --x)")
    _add_plot_args(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=cmd_sweep)

    q = subparsers.add_parser("sweep-plot", help="plot a metric of a finished sweep",
                              description="Plot a metric of DIR/sweep.csv over one "
                                          "parameter (lines) or two (heatmap).")
    q.add_argument("dir", type=Path, help="the --out folder of a sweep")
    q.add_argument("--metric", required=True)
    _add_plot_args(q)
    q.set_defaults(handler=cmd_sweep_plot)


def cmd_sweep(args) -> int:
    from .cli import EXIT_RUN_FAILED, UsageError

    spec = load_spec(args.spec)
    if args.stop is not None:
        if not (math.isfinite(args.stop) and args.stop > 0):
            raise UsageError(f"--stop {args.stop}: must be a positive finite number of seconds")
        spec = spec.with_changes(stop_time=float(args.stop))
    if (args.plot is None) != (args.x is None) or (args.y is not None and args.plot is None):
        raise UsageError("--plot METRIC needs --x PARAM (and optionally --y PARAM), "
                         "and --x/--y need --plot")
    plots = [(args.plot, args.x, args.y)] if args.plot else []
    outcome = run_sweep(spec, args.out, workers=args.workers, scheduler=args.scheduler,
                        resume=args.resume, engine=args.engine, fmus_dir=args.fmus,
                        ssp=args.system, limit=args.limit, progress=not args.no_progress,
                        plots=plots)
    done = outcome.skipped + outcome.ok
    print(f"wrote {outcome.csv_path}: {done} of {outcome.total} runs ok"
          + (f" ({outcome.skipped} from before)" if outcome.skipped else "")
          + (f", {outcome.failed} failed (see the error column)" if outcome.failed else "")
          + f"; {outcome.wall_time_s:.1f} s on {outcome.workers} worker(s)")
    if outcome.ok + outcome.failed == 0:
        print("nothing left to run")
    for path in outcome.plots:
        print(f"wrote {path}")
    return EXIT_RUN_FAILED if outcome.failed else 0


def cmd_sweep_plot(args) -> int:
    from .cli import UsageError

    if args.x is None:
        raise UsageError("sweep-plot needs --x PARAM")
    print(f"wrote {plot_sweep(args.dir, args.metric, args.x, args.y)}")
    return 0
