"""``trackcosim sweep``: parameter sweeps of one case, run on Dask.

The spec (TOML or YAML), its checks and the run list are in :mod:`orchestrator.sweepspec`
(its docstring gives the format), one run on a worker in :mod:`orchestrator.sweeprun`, the
plots in :mod:`orchestrator.sweepplot`; this module runs the sweep and holds the command
line.  The names those modules export are also importable from here.

Execution: a ``distributed.LocalCluster`` of worker processes (``--workers N``, default:
the cores; one thread each, since Python FMUs hold the GIL), or an existing cluster
(``--scheduler ADDRESS``; its workers must see the same paths), or this process
(``--workers 0``, no Dask).  Each worker is warmed up first and keeps its FMU instances
in a cache between runs (see :mod:`orchestrator.sweeprun`).  On our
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

import contextlib
import json
import logging
import math
import os
import shutil
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import TrackcosimError
from .sweepplot import check_plot_names as check_plot_names
from .sweepplot import plot_path as plot_path
from .sweepplot import plot_sweep as plot_sweep
from .sweeprun import FAULT_EXIT_CODE as FAULT_EXIT_CODE
from .sweeprun import clear_cache as clear_cache
from .sweeprun import execute_run as execute_run
from .sweeprun import warm_up as warm_up
from .sweeprun import worker_stats as worker_stats
from .sweepspec import CSV_NAME as CSV_NAME
from .sweepspec import DIRECT_METRICS as DIRECT_METRICS
from .sweepspec import EXTRA_METRICS as EXTRA_METRICS
from .sweepspec import FAULTS as FAULTS
from .sweepspec import META_NAME as META_NAME
from .sweepspec import RANDOM_KEYS as RANDOM_KEYS
from .sweepspec import RANGE_KEYS as RANGE_KEYS
from .sweepspec import SPECIAL as SPECIAL
from .sweepspec import STATUS_COLUMNS as STATUS_COLUMNS
from .sweepspec import TOP_KEYS as TOP_KEYS
from .sweepspec import Axis as Axis
from .sweepspec import Run as Run
from .sweepspec import SweepSpec as SweepSpec
from .sweepspec import SweepSpecError as SweepSpecError
from .sweepspec import _close, _CsvSink
from .sweepspec import csv_columns as csv_columns
from .sweepspec import format_value as format_value
from .sweepspec import load_spec as load_spec
from .sweepspec import make_task as make_task
from .sweepspec import metric_names as metric_names
from .sweepspec import parse_value as parse_value
from .sweepspec import plan_digest as plan_digest
from .sweepspec import plan_runs as plan_runs
from .sweepspec import read_rows as read_rows
from .sweepspec import run_list as run_list
from .sweepspec import run_settings as run_settings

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

        A dying worker must take down only the run it was running, so at most one run per
        worker thread is in flight: the next one is submitted as one finishes (a run takes
        about a second; the round trip costs milliseconds).  Submitting everything at once
        let the scheduler hand a second run to a worker that then died, and that run was
        lost with it (seen once in CI).  While a dead worker is being replaced the count
        of threads can read high for a moment; it never exceeds the count at the start.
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

        most = slots = self._slots()
        submit(slots)
        try:
            for fut, result in done:
                _, task = running.pop(fut.key)
                if not isinstance(result, dict):
                    # workers come and go (a dead one is restarted by its nanny)
                    slots = min(most, self._slots())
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
