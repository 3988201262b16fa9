"""A thin Pythonic layer over fmpy for FMI 2.0 co-simulation FMUs.

Two things live here:

- :func:`read_model` reads an FMU's ``modelDescription.xml`` into a small
  :class:`ModelInfo` (variables by name, units, output dependencies, capability flags).
- :class:`FMUSlave` wraps one instance of one FMU.  Every FMI status is checked: an error
  status raises :class:`~orchestrator.errors.FMUError` naming the component, the FMI
  function, the status, the simulation time and the FMU's own log messages; a warning is
  logged and the run goes on.

The per-step calls (``fmi2SetReal``/``fmi2GetReal``/``fmi2DoStep``) bypass fmpy's generic
call wrapper: they call the shared library through ctypes prototypes with value-reference
and value arrays built once (:class:`RealPort`).

Log messages of the FMUs reach Python through fmpy's native logger proxy, which formats
the printf-style message.  The proxy keeps *one* process-wide Python callback, so this
module registers one dispatcher that routes each message to its instance (by the
``componentEnvironment`` pointer, else by instance name).  Code that registers another
logger through ``fmpy.logging.addLoggerProxy`` later in the same process takes the
messages away from live :class:`FMUSlave` objects until the next ``instantiate()``.
"""

from __future__ import annotations

import ctypes
import difflib
import itertools
import logging
import math
import shutil
import weakref
import zipfile
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from ctypes import byref, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import fmpy
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    defaultCallbacks,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2CoSimulation,
)

from .errors import FMUError, FMULoadError, SystemStructureError

__all__ = [
    "FMUSlave",
    "ModelInfo",
    "RealPort",
    "SlaveLike",
    "Variable",
    "close_matches",
    "read_model",
]

_log = logging.getLogger(__name__)

STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
_LOG_LEVELS = (logging.DEBUG, logging.WARNING, logging.ERROR, logging.ERROR, logging.CRITICAL)
BASIC_TYPES = ("Real", "Integer", "Boolean", "String")
MAX_LOG_LINES = 200
MESSAGES_IN_ERRORS = 20


def status_name(status: int) -> str:
    """Return the FMI status name of an integer status code."""
    return STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) else f"illegal({status})"


def close_matches(name: str, candidates: Iterable[str], n: int = 3) -> list[str]:
    """Return up to ``n`` names of ``candidates`` that resemble ``name``."""
    return difflib.get_close_matches(name, list(candidates), n=n, cutoff=0.6)


# ---------------------------------------------------------------------------------------
# model description
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Variable:
    """One scalar variable of an FMU (units as declared, ``''`` if none)."""

    name: str
    value_reference: int
    type: str
    causality: str
    variability: str
    unit: str = ""
    start: Any = None
    description: str = ""
    initial: str | None = None


@dataclass(frozen=True)
class ModelInfo:
    """What the master needs to know of one FMU, read from its ``modelDescription.xml``.

    ``output_dependencies`` maps each output to the names of the inputs it depends on
    directly (feedthrough), or to ``None`` if the FMU does not declare dependencies
    (which means: it may depend on every input).
    """

    path: str
    fmi_version: str
    model_name: str
    model_identifier: str | None
    guid: str
    variables: dict[str, Variable]
    output_dependencies: dict[str, tuple[str, ...] | None]
    can_get_and_set_fmu_state: bool = False
    can_serialize_fmu_state: bool = False
    can_be_instantiated_only_once_per_process: bool = False
    needs_execution_tool: bool = False
    platforms: tuple[str, ...] = ()
    unit_definitions: dict[str, dict[str, float]] = field(default_factory=dict)
    default_step_size: float | None = None

    def names(self, causality: str | None = None, type: str | None = None) -> list[str]:
        """Names of the variables with the given causality and/or type, in file order."""
        return [
            v.name
            for v in self.variables.values()
            if (causality is None or v.causality == causality) and (type is None or v.type == type)
        ]

    @property
    def inputs(self) -> list[str]:
        """Names of the input variables."""
        return self.names("input")

    @property
    def outputs(self) -> list[str]:
        """Names of the output variables."""
        return self.names("output")

    @property
    def parameters(self) -> list[str]:
        """Names of the (settable) parameters."""
        return self.names("parameter")


def _typed_start(type_: str, text: str | None) -> Any:
    if text is None:
        return None
    try:
        if type_ == "Real":
            return float(text)
        if type_ in ("Integer", "Enumeration"):
            return int(text)
        if type_ == "Boolean":
            return text.strip() in ("true", "1")
    except ValueError:
        return text
    return text


MAX_DESCRIPTION_BYTES = 64 * 1024 * 1024


def _description_bytes(path: Path) -> bytes:
    """The raw modelDescription.xml of an FMU file or extracted folder, with clear errors."""
    if path.is_dir():
        md = path / "modelDescription.xml"
        if not md.is_file():
            raise FMULoadError(str(path), "the folder has no modelDescription.xml",
                               "Point at an .fmu file or at the folder it was extracted to")
        return md.read_bytes()
    size = path.stat().st_size
    if size == 0:
        raise FMULoadError(str(path), "the file is empty", "Rebuild or re-export the FMU")
    with path.open("rb") as f:
        head = f.read(4)
    try:
        with zipfile.ZipFile(path) as zf:
            try:
                info = zf.getinfo("modelDescription.xml")
            except KeyError:
                names = zf.namelist()
                shown = ", ".join(names[:5]) + (" ..." if len(names) > 5 else "")
                raise FMULoadError(
                    str(path), "the archive has no modelDescription.xml at its root "
                    f"(it holds: {shown or 'nothing'})",
                    "An FMU is a zip archive with modelDescription.xml at the top level; "
                    "re-export it") from None
            if info.file_size > MAX_DESCRIPTION_BYTES:
                raise FMULoadError(
                    str(path), f"modelDescription.xml would decompress to {info.file_size} "
                    "bytes", "Refused as a likely zip bomb; check where the FMU comes from")
            return zf.read(info)
    except zipfile.BadZipFile as exc:
        if head.startswith(b"PK"):
            reason = f"the zip archive is truncated or corrupt ({exc})"
            fix = "Copy or download the FMU again (the file is incomplete)"
        else:
            reason = "the file is not a zip archive"
            fix = "An FMU is a zip archive (.fmu); check that this is the right file"
        raise FMULoadError(str(path), reason, fix) from None


def check_model_description(path: Path, data: bytes) -> None:
    """Parse safely (no DTD, no entities) and check the FMI version before fmpy reads it."""
    from defusedxml import DefusedXmlException
    from defusedxml.ElementTree import ParseError, fromstring

    where = str(path)
    try:
        root = fromstring(data, forbid_dtd=True)
    except DefusedXmlException as exc:
        raise FMULoadError(
            where, f"modelDescription.xml declares a DTD or entities ({type(exc).__name__})",
            "FMI model descriptions use neither; refused so that no entity is expanded or "
            "fetched. Re-export the FMU") from None
    except ParseError as exc:
        line, col = getattr(exc, "position", (None, None))
        raise FMULoadError(
            where, f"modelDescription.xml is not well-formed XML (line {line}, column {col}: "
            f"{exc})", "Fix or re-export the FMU") from None
    if root.tag != "fmiModelDescription":
        raise FMULoadError(where, f"the root element of modelDescription.xml is <{root.tag}>, "
                           "not <fmiModelDescription>", "Re-export the FMU")
    version = root.get("fmiVersion", "")
    if not version.startswith("2."):
        raise FMULoadError(
            where, f"this is an FMI {version or '(no fmiVersion)'} FMU",
            "trackcosim runs FMI 2.0 FMUs; export the model as FMI 2.0 Co-Simulation")
    if root.find("CoSimulation") is None:
        kind = "Model Exchange only" if root.find("ModelExchange") is not None else "neither"
        raise FMULoadError(
            where, f"the FMU does not support Co-Simulation (it is {kind})",
            "Export it as an FMI 2.0 Co-Simulation FMU (with its own solver)")


def read_model(path: str | Path) -> ModelInfo:
    """Read the model description of an FMU (file or extracted directory).

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file or a directory holding an extracted FMU.

    Returns
    -------
    ModelInfo

    Raises
    ------
    FMULoadError
        If the file does not exist or its model description cannot be read.
    """
    path = Path(path)
    if not path.exists():
        raise FMULoadError(str(path), "the file does not exist", "Check the path (build the FMU?)")
    check_model_description(path, _description_bytes(path))
    try:
        md = fmpy.read_model_description(str(path), validate=True)
    except Exception as exc:  # fmpy raises bare Exception, ValidationError, lxml errors
        text = str(exc).strip().replace("\n", " ")
        raise FMULoadError(
            str(path),
            f"modelDescription.xml does not conform to the FMI 2.0 schema: {text}",
            "Fix the exporting tool's settings or the XML (an FMI 2.0 modelDescription.xml "
            "must validate against fmi2ModelDescription.xsd)",
        ) from exc
    variables: dict[str, Variable] = {}
    for v in md.modelVariables:
        unit = v.unit or (v.declaredType.unit if v.declaredType is not None else None) or ""
        variables[v.name] = Variable(
            name=v.name,
            value_reference=int(v.valueReference),
            type=v.type,
            causality=v.causality or "local",
            variability=v.variability or ("continuous" if v.type == "Real" else "discrete"),
            unit=unit,
            start=_typed_start(v.type, v.start),
            description=v.description or "",
            initial=v.initial,
        )
    deps: dict[str, tuple[str, ...] | None] = {}
    for unknown in md.outputs:
        if unknown.variable is None:
            continue
        if unknown.dependencies is None:
            deps[unknown.variable.name] = None
        else:
            deps[unknown.variable.name] = tuple(
                d.name for d in unknown.dependencies if d.causality == "input"
            )
    for name, var in variables.items():  # outputs missing from ModelStructure: unknown
        if var.causality == "output":
            deps.setdefault(name, None)
    cs = md.coSimulation
    units = {}
    for u in md.unitDefinitions:
        if u.baseUnit is not None:
            b = u.baseUnit
            units[u.name] = {
                k: getattr(b, k) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
            } | {"factor": float(b.factor), "offset": float(b.offset)}
        else:
            units[u.name] = {}
    try:
        platforms = tuple(fmpy.supported_platforms(str(path)))
    except Exception:  # platform listing is informative only
        platforms = ()
    de = md.defaultExperiment
    step = float(de.stepSize) if de is not None and de.stepSize is not None else None
    return ModelInfo(
        path=str(path),
        fmi_version=md.fmiVersion or "",
        model_name=md.modelName or "",
        model_identifier=cs.modelIdentifier if cs is not None else None,
        guid=md.guid or "",
        variables=variables,
        output_dependencies=deps,
        can_get_and_set_fmu_state=bool(cs and cs.canGetAndSetFMUstate),
        can_serialize_fmu_state=bool(cs and cs.canSerializeFMUstate),
        can_be_instantiated_only_once_per_process=bool(
            cs and cs.canBeInstantiatedOnlyOncePerProcess
        ),
        needs_execution_tool=bool(cs and cs.needsExecutionTool),
        platforms=platforms,
        unit_definitions=units,
        default_step_size=step,
    )


# ---------------------------------------------------------------------------------------
# the slave interface the master relies on
# ---------------------------------------------------------------------------------------


class SlaveLike(Protocol):
    """What :class:`~orchestrator.master.Master` needs of a slave (FMUSlave or a fake)."""

    name: str

    def instantiate(self) -> None: ...
    def setup_experiment(self, t0: float, stop: float | None = None) -> None: ...
    def enter_initialization_mode(self) -> None: ...
    def exit_initialization_mode(self) -> None: ...
    def set_parameters(self, values: Mapping[str, Any]) -> None: ...
    def resolve(self, names: Sequence[str]) -> list[int]: ...
    def set_real(self, vrs: Sequence[int], values: Sequence[float]) -> None: ...
    def get_real(self, vrs: Sequence[int]) -> list[float]: ...
    def do_step(self, t: float, h: float) -> None: ...
    def reset(self) -> None: ...
    def terminate(self) -> None: ...


# ---------------------------------------------------------------------------------------
# logger dispatch (one native proxy per process, see module docstring)
# ---------------------------------------------------------------------------------------

_by_env: weakref.WeakValueDictionary[int, FMUSlave] = weakref.WeakValueDictionary()
_by_name: weakref.WeakValueDictionary[str, FMUSlave] = weakref.WeakValueDictionary()
_env_ids = itertools.count(1)


def _dispatch_log(env: int | None, instance: bytes | None, status: int, category: bytes | None,
                  message: bytes | None) -> None:
    name = instance.decode("utf-8", "replace") if instance else "?"
    slave = _by_env.get(env) if env else None
    if slave is None:
        slave = _by_name.get(name)
    text = message.decode("utf-8", "replace") if message else ""
    cat = category.decode("utf-8", "replace") if category else ""
    line = f"[{status_name(status)}] {cat}: {text}" if cat else f"[{status_name(status)}] {text}"
    level = _LOG_LEVELS[status] if 0 <= status < len(_LOG_LEVELS) else logging.ERROR
    if slave is None:
        logging.getLogger(f"trackcosim.fmu.{name}").log(level, "%s", line)
        return
    slave._messages.append(line)
    slave._logger.log(level, "%s", line)


_DISPATCH = fmi2CallbackLoggerTYPE(_dispatch_log)

try:
    from fmpy.logging import addLoggerProxy
except (ImportError, OSError):  # pragma: no cover - fmpy ships the proxy for linux64
    addLoggerProxy = None


def _make_callbacks(env_id: int) -> fmi2CallbackFunctions:
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _DISPATCH
    callbacks.allocateMemory = defaultCallbacks.allocateMemory
    callbacks.freeMemory = defaultCallbacks.freeMemory
    callbacks.componentEnvironment = env_id
    if addLoggerProxy is not None:
        addLoggerProxy(byref(callbacks))
    return callbacks


# ---------------------------------------------------------------------------------------
# the slave
# ---------------------------------------------------------------------------------------

_TRUE = c_int(1)


def _raw_function(dll: ctypes.CDLL, name: str) -> Any:
    """A ctypes function returning int with *no* argtypes: the caller passes ctypes objects.

    Skipping ctypes' per-argument conversion saves about 1 us per call (measured on
    fmi2GetReal of a pythonfmu FMU: 2.8 us instead of 4.0 us); every argument on the hot
    path is therefore a prebuilt ctypes object of exactly the C type.
    """
    func = ctypes.CFUNCTYPE(c_int)((name, dll))
    func.argtypes = None
    return func


_live_single_instance: set[str] = set()  # GUIDs of live canBeInstantiatedOnlyOnce FMUs


class RealPort:
    """Batched access to a fixed list of Real variables of one slave.

    Built by :meth:`FMUSlave.real_port`; the value-reference and value arrays are
    allocated once, so :meth:`get` and :meth:`set` are one ctypes call each.
    """

    __slots__ = ("_get", "_in", "_n", "_nc", "_out", "_set", "_slave", "_vr", "names",
                 "value_references")

    def __init__(self, slave: FMUSlave, names: Sequence[str]) -> None:
        self.names = list(names)
        self.value_references = slave.resolve(self.names)
        self._slave = slave
        self._n = len(self.names)
        self._nc = c_size_t(self._n)
        self._vr = (c_uint * self._n)(*self.value_references)
        self._out = (c_double * self._n)()
        self._in = (c_double * self._n)()
        self._get = slave._getReal
        self._set = slave._setReal

    def __len__(self) -> int:
        return self._n

    def get(self) -> list[float]:
        """Return the current values (one ``fmi2GetReal`` call)."""
        component = self._slave._cv
        if component is None:
            raise self._slave._not_instantiated("fmi2GetReal")
        status = self._get(component, self._vr, self._nc, self._out)
        if status:
            self._slave._check("fmi2GetReal", status)
        return self._out[:]

    def set(self, values: Sequence[float]) -> None:
        """Set the values, in the order of :attr:`names` (one ``fmi2SetReal`` call)."""
        component = self._slave._cv
        if component is None:
            raise self._slave._not_instantiated("fmi2SetReal")
        self._in[:] = values
        status = self._set(component, self._vr, self._nc, self._in)
        if status:
            self._slave._check("fmi2SetReal", status)


class FMUSlave:
    """One instance of one FMI 2.0 co-simulation FMU.

    Parameters
    ----------
    name : str
        Instance (component) name; used in messages and as the FMI instance name.
    fmu_path : str or Path
        The ``.fmu`` file.
    unzipdir : str or Path, optional
        A directory where the FMU is already extracted (share it between several
        instances of one FMU).  If omitted, the FMU is extracted into a temporary
        directory that :meth:`close` removes.
    model : ModelInfo, optional
        The FMU's model description, if already read.
    """

    def __init__(
        self,
        name: str,
        fmu_path: str | Path,
        unzipdir: str | Path | None = None,
        model: ModelInfo | None = None,
    ) -> None:
        self.name = name
        self.path = Path(fmu_path)
        self.model = model if model is not None else read_model(self.path)
        self._logger = logging.getLogger(f"trackcosim.fmu.{name}")
        self._messages: deque[str] = deque(maxlen=MAX_LOG_LINES)
        self.time = math.nan
        self._c: int | None = None  # the fmi2Component as an int, for fmpy's wrappers
        self._cv: c_void_p | None = None  # the same as a ctypes object, for raw calls
        self._callbacks: fmi2CallbackFunctions | None = None
        self._fatal = False
        self._initialized = False
        md = self.model
        if not md.fmi_version.startswith("2."):
            raise FMULoadError(str(self.path), f"FMI version is {md.fmi_version!r}",
                               "Only FMI 2.0 FMUs are supported; export the model as FMI 2.0")
        if md.model_identifier is None:
            raise FMULoadError(str(self.path), "the FMU does not support co-simulation",
                               "Export it as a co-simulation FMU")
        self._owns_dir = unzipdir is None
        try:
            self.unzipdir = Path(fmpy.extract(str(self.path)) if unzipdir is None else unzipdir)
        except Exception as exc:  # fmpy raises bare Exception on illegal entries
            raise FMULoadError(str(self.path), f"cannot extract ({exc})",
                               "Check that the FMU is a valid zip archive") from exc
        try:
            self._fmu = FMU2Slave(guid=md.guid, modelIdentifier=md.model_identifier,
                                  unzipDirectory=str(self.unzipdir), instanceName=name)
        except Exception as exc:  # fmpy raises bare Exception when the library is missing
            self._remove_dir()
            raise FMULoadError(
                str(self.path), str(exc),
                f"The FMU must contain a binary for this platform (it has: "
                f"{', '.join(md.platforms) or 'none'})") from exc
        dll = self._fmu.dll
        self._getReal = _raw_function(dll, "fmi2GetReal")
        self._setReal = _raw_function(dll, "fmi2SetReal")
        self._doStep = _raw_function(dll, "fmi2DoStep")
        self._env_id = next(_env_ids)
        self._vr_cache: dict[str, int] = {
            n: v.value_reference for n, v in md.variables.items()
        }

    # -- context manager and diagnostics ------------------------------------------------

    def __enter__(self) -> FMUSlave:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"FMUSlave({self.name!r}, {str(self.path)!r})"

    @property
    def messages(self) -> list[str]:
        """The last log messages of this instance (at most 200), oldest first."""
        return list(self._messages)

    def _recent(self) -> list[str]:
        return list(self._messages)[-MESSAGES_IN_ERRORS:]

    def _error(self, function: str, status: str, detail: str = "") -> FMUError:
        return FMUError(self.name, function, status, self.time, self._recent(), detail)

    def _check(self, function: str, status: int) -> None:
        """Handle a non-OK status: log a warning, raise FMUError on anything worse."""
        if status == 1:
            self._logger.warning("%s returned fmi2Warning at t = %r s; last messages: %s",
                                 function, self.time, " | ".join(self._recent()[-3:]))
            return
        if status == 4:
            self._fatal = True
        raise self._error(function, status_name(status))

    def _not_instantiated(self, function: str) -> FMUError:
        return self._error(function, "NotInstantiated",
                           "Call instantiate() before any other FMI function.")

    def _call(self, function: str, *args: Any) -> int:
        if self._c is None:
            raise self._not_instantiated(function)
        try:
            status = getattr(self._fmu, function)(self._c, *args)
        except FMICallException as exc:
            if exc.status == 4:
                self._fatal = True
            raise self._error(function, status_name(exc.status)) from None
        if status == 1:
            self._check(function, status)
        return status

    # -- life cycle ---------------------------------------------------------------------

    def instantiate(self, visible: bool = False, logging_on: bool = True) -> None:
        """Create the FMU instance (``fmi2Instantiate``).

        ``logging_on`` defaults to True because some FMUs (pythonfmu's among them) pass
        no message at all -- not even errors -- to the logger otherwise.  Messages with
        status OK are logged at DEBUG level.
        """
        md = self.model
        if md.can_be_instantiated_only_once_per_process:
            if md.guid in _live_single_instance:
                raise self._error("fmi2Instantiate", "Refused",
                                  "The FMU declares canBeInstantiatedOnlyOncePerProcess and "
                                  "another instance is alive; use one instance or processes.")
            _live_single_instance.add(md.guid)
        self._callbacks = _make_callbacks(self._env_id)
        _by_env[self._env_id] = self
        _by_name[self.name] = self
        resources = (self.unzipdir / "resources").absolute().as_uri()
        try:
            component = self._fmu.fmi2Instantiate(
                self.name.encode("utf-8"), fmi2CoSimulation, md.guid.encode("utf-8"),
                resources.encode("utf-8"), byref(self._callbacks), int(visible), int(logging_on))
        except FMICallException as exc:  # pragma: no cover - fmi2Instantiate has no status
            raise self._error("fmi2Instantiate", status_name(exc.status)) from None
        if not component:
            raise self._error("fmi2Instantiate", "NULL",
                              "Instantiation failed; the FMU's log messages say why.")
        self._c = component
        self._cv = c_void_p(component)
        self._fmu.component = component
        self._fmu.callbacks = self._callbacks

    def setup_experiment(self, t0: float, stop: float | None = None,
                         tolerance: float | None = None) -> None:
        """``fmi2SetupExperiment`` with start time ``t0`` [s] and optional stop time [s]."""
        self.time = t0
        self._call("fmi2SetupExperiment", int(tolerance is not None), tolerance or 0.0,
                   float(t0), int(stop is not None), 0.0 if stop is None else float(stop))

    def enter_initialization_mode(self) -> None:
        """``fmi2EnterInitializationMode``."""
        self._call("fmi2EnterInitializationMode")

    def exit_initialization_mode(self) -> None:
        """``fmi2ExitInitializationMode``."""
        self._call("fmi2ExitInitializationMode")
        self._initialized = True

    def reset(self) -> None:
        """``fmi2Reset``: back to the instantiated state (parameters at start values).

        The captured log messages are cleared too, so an error in the next run shows only
        that run's messages."""
        self._call("fmi2Reset")
        self._messages.clear()
        self._initialized = False
        self.time = math.nan

    def terminate(self) -> None:
        """``fmi2Terminate``."""
        self._call("fmi2Terminate")
        self._initialized = False

    def free_instance(self) -> None:
        """``fmi2FreeInstance`` (and unload the shared library)."""
        if self._c is None:
            return
        if not self._fatal:
            self._fmu.fmi2FreeInstance(self._c)
        self._fmu.freeLibrary()
        self._c = None
        self._cv = None
        self._fmu.component = None
        _by_env.pop(self._env_id, None)
        _live_single_instance.discard(self.model.guid)

    def close(self) -> None:
        """Terminate (if initialized), free the instance and remove an owned temp dir."""
        try:
            if self._c is not None and self._initialized and not self._fatal:
                self.terminate()
        except FMUError as exc:
            self._logger.warning("terminate failed while closing: %s", exc)
        finally:
            self.free_instance()
            self._remove_dir()

    def _remove_dir(self) -> None:
        if self._owns_dir and getattr(self, "unzipdir", None) is not None:
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            self._owns_dir = False

    # -- values -------------------------------------------------------------------------

    def resolve(self, names: Sequence[str]) -> list[int]:
        """Value references of ``names``.

        Raises
        ------
        SystemStructureError
            Listing every unknown name with the closest existing names.
        """
        cache = self._vr_cache
        missing = [n for n in names if n not in cache]
        if missing:
            raise SystemStructureError([
                f"component '{self.name}' ({self.path.name}) has no variable '{n}'"
                + (f"; did you mean {', '.join(map(repr, close_matches(n, cache)))}?"
                   if close_matches(n, cache) else "")
                for n in missing
            ])
        return [cache[n] for n in names]

    def set_real(self, vrs: Sequence[int], values: Sequence[float]) -> None:
        """``fmi2SetReal`` of ``values`` to the value references ``vrs``."""
        if self._cv is None:
            raise self._not_instantiated("fmi2SetReal")
        n = len(vrs)
        status = self._setReal(self._cv, (c_uint * n)(*vrs), c_size_t(n), (c_double * n)(*values))
        if status:
            self._check("fmi2SetReal", status)

    def get_real(self, vrs: Sequence[int]) -> list[float]:
        """``fmi2GetReal`` of the value references ``vrs``."""
        if self._cv is None:
            raise self._not_instantiated("fmi2GetReal")
        n = len(vrs)
        out = (c_double * n)()
        status = self._getReal(self._cv, (c_uint * n)(*vrs), c_size_t(n), out)
        if status:
            self._check("fmi2GetReal", status)
        return out[:]

    def real_port(self, names: Sequence[str]) -> RealPort:
        """A :class:`RealPort` for batched access to the Real variables ``names``."""
        return RealPort(self, names)

    def set_values(self, values: Mapping[str, Any]) -> None:
        """Set variables of any basic type; each value is converted to the variable's type.

        Raises
        ------
        SystemStructureError
            For unknown names and values that do not fit the variable's type.
        """
        self.resolve(list(values))
        groups: dict[str, tuple[list[int], list[Any]]] = {t: ([], []) for t in BASIC_TYPES}
        problems = []
        for name, value in values.items():
            var = self.model.variables[name]
            try:
                converted = _convert(var.type, value)
            except (TypeError, ValueError) as exc:
                problems.append(f"'{self.name}.{name}' ({var.type}): {exc}")
                continue
            groups[var.type][0].append(var.value_reference)
            groups[var.type][1].append(converted)
        if problems:
            raise SystemStructureError(problems)
        for type_, (vrs, vals) in groups.items():
            if not vrs:
                continue
            n = len(vrs)
            vr = (c_uint * n)(*vrs)
            if type_ == "Real":
                self._call("fmi2SetReal", vr, n, (c_double * n)(*vals))
            elif type_ == "Integer":
                self._call("fmi2SetInteger", vr, n, (c_int * n)(*vals))
            elif type_ == "Boolean":
                self._call("fmi2SetBoolean", vr, n, (c_int * n)(*vals))
            else:
                self._call("fmi2SetString", vr, n,
                           (c_char_p * n)(*(s.encode("utf-8") for s in vals)))

    def set_parameters(self, values: Mapping[str, Any]) -> None:
        """Set parameter values (typed by the variables' types); see :meth:`set_values`."""
        self.set_values(values)

    # -- stepping -----------------------------------------------------------------------

    def do_step(self, t: float, h: float) -> None:
        """``fmi2DoStep`` from ``t`` [s] over ``h`` [s]; Discard and worse raise FMUError."""
        if self._cv is None:
            raise self._not_instantiated("fmi2DoStep")
        self.time = t
        status = self._doStep(self._cv, c_double(t), c_double(h), _TRUE)
        if status:
            self._check("fmi2DoStep", status)
        self.time = t + h

    # -- state --------------------------------------------------------------------------

    def _require_state(self, serialize: bool = False) -> None:
        if not self.model.can_get_and_set_fmu_state or (
            serialize and not self.model.can_serialize_fmu_state
        ):
            flag = "canSerializeFMUstate" if serialize else "canGetAndSetFMUstate"
            raise self._error("fmi2GetFMUstate", "Unsupported",
                              f"The FMU does not declare {flag}=\"true\" (pythonfmu: build "
                              "with --handle-state).")

    def get_state(self) -> c_void_p:
        """``fmi2GetFMUstate``: a new opaque state (free it with :meth:`free_state`)."""
        self._require_state()
        state = c_void_p()
        self._call("fmi2GetFMUstate", byref(state))
        return state

    def set_state(self, state: c_void_p) -> None:
        """``fmi2SetFMUstate``."""
        self._require_state()
        self._call("fmi2SetFMUstate", state)

    def free_state(self, state: c_void_p) -> None:
        """``fmi2FreeFMUstate``."""
        self._call("fmi2FreeFMUstate", byref(state))

    def serialize_state(self, state: c_void_p) -> bytes:
        """``fmi2SerializedFMUstateSize`` + ``fmi2SerializeFMUstate``."""
        self._require_state(serialize=True)
        size = c_size_t()
        self._call("fmi2SerializedFMUstateSize", state, byref(size))
        buffer = ctypes.create_string_buffer(size.value)
        self._call("fmi2SerializeFMUstate", state, buffer, size)
        return buffer.raw

    def deserialize_state(self, data: bytes) -> c_void_p:
        """``fmi2DeSerializeFMUstate``: a new state from :meth:`serialize_state` bytes."""
        self._require_state(serialize=True)
        state = c_void_p()
        buffer = ctypes.create_string_buffer(data, len(data))
        self._call("fmi2DeSerializeFMUstate", buffer, len(data), byref(state))
        return state


def _convert(type_: str, value: Any) -> Any:
    """Convert a Python value to the FMI basic type ``type_`` (refusing lossy changes)."""
    if type_ == "Real":
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"expected a real number, got {value!r}")
        return float(value)
    if type_ == "Integer":
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"expected an integer, got {value!r}")
        if value != int(value):
            raise ValueError(f"expected an integer, got {value!r}")
        return int(value)
    if type_ == "Boolean":
        if not isinstance(value, bool | int) or value not in (0, 1):
            raise TypeError(f"expected a boolean, got {value!r}")
        return int(bool(value))
    if type_ == "String":
        if not isinstance(value, str):
            raise TypeError(f"expected a string, got {value!r}")
        return value
    raise TypeError(f"variables of type {type_} cannot be set")
