"""Generic FMI 2.0 Co-Simulation slave for any :class:`components.block.Block` (pythonfmu 0.7.0).

A thin slave script only names its block::

    from fmus._slave import BlockSlave
    from components.plant import Plant

    class PlantSlave(BlockSlave):
        block_class = Plant

and is built with :func:`orchestrator.build.build_block_fmu`, which bundles this file as
``tc_<hash>/slave_base.py`` next to a renamed copy of ``components`` and rewrites the imports.

Variables (value reference = position, in this order):

- every ``PARAMETERS`` entry: causality parameter, variability fixed, initial exact (the
  block is constructed from them in ``fmi2ExitInitializationMode``; setting one afterwards
  is refused),
- every ``INPUTS`` entry: Real input, variability continuous (connectable from any output),
- every ``OUTPUTS`` entry: Real output, initial calculated, variability continuous for a
  ``CONTINUOUS`` block and discrete otherwise; ``ModelStructure`` declares the real
  dependencies from ``Var.depends_on``.

Statuses.  The FMU's binary is trackcosim's status shim (``fmus/shim/tc_shim.c``, built in
by :func:`orchestrator.build.build_block_fmu`) in front of pythonfmu's library: every call
returns the worst of pythonfmu's status and the statuses logged during the call.  So this
class reports fmi2Warning/fmi2Error by *logging* at that status and returning normally:

=============================================  =========================================
what happens                                   the FMI call returns, the instance
=============================================  =========================================
block code logs a warning (``logging``, see    fmi2Warning; the call completed normally
below) during a call
bad parameter or initial input at              fmi2Error, message names the parameter and
``fmi2ExitInitializationMode``                 what is accepted; not initialized: every
(ParameterError, InputError, non-finite        later fmi2DoStep is fmi2Error ("not
initial output)                                initialized because ...")
non-finite input, or step size not finite      fmi2Error naming the input and the time;
and positive, at ``fmi2DoStep``                state unchanged (a master may retry)
block's ``step`` raises InputError             fmi2Error; the block is expected to refuse
                                               before it changes its state
non-finite output after a step                 fmi2Error; the state is invalid: fmi2DoStep
                                               is refused until fmi2SetFMUstate or
                                               fmi2Reset
``fmi2DoStep`` before initialization or after  fmi2Error, nothing done
``fmi2Terminate``; get/set of a wrong value
reference or kind; setting a fixed parameter
after initialization; a foreign FMU state
any other exception (a bug)                    fmi2Fatal (pythonfmu releases the Python
                                               instance; no further call is allowed)
=============================================  =========================================

fmi2Discard is not used: FMI reserves it for a step that was not completed but could be
retried (e.g. with a smaller step) from the unchanged state, and no block here can refuse a
step for that reason.  (pythonfmu maps ``do_step`` returning False to fmi2Discard; the
refusals above return False *and* log an error, so they are fmi2Error.)  FMI allows only
fmi2SetFMUstate, fmi2Reset, fmi2Terminate and fmi2FreeInstance after fmi2Error; neither
the shim nor this class enforces that, both stay lenient (a master may retry a refused
step with finite inputs).

Block code reports non-fatal conditions through the standard :mod:`logging` module
(``logging.getLogger(__name__).warning(...)``): inside an FMU, the bundled packages'
loggers (``tc_<hash>.*``) feed a handler that logs each record through the slave that is
running the block (WARNING -> fmi2Warning, ERROR and worse -> fmi2Error, lower ->
fmi2OK), and do not propagate to the host's root logger (the host sees them as FMU
messages instead).  Outside an FMU (the direct engine) the same records go to the host's
logging as usual.

What pythonfmu 0.7.0 itself does (read in its C++ wrapper):

- any Python exception becomes ``fmi2Fatal`` and the wrapper releases the Python instance;
  its own log line says only "unknown error".  So every failure is logged here first.
- messages reach its logger only if it was instantiated with ``loggingOn=fmi2True``; the
  shim always instantiates it so and filters what reaches the host itself.
- ``fmi2GetFMUstate`` returns whatever ``_get_fmu_state`` returns (kept by reference);
  serialisation goes through the static ``_fmu_state_to_bytes``/``_fmu_state_from_bytes``.
  Here the state is every variable value plus ``block.get_state()``, JSON-normalised.
- the slave class is found at every ``fmi2Instantiate`` by re-executing the slave script
  and taking the class with the deepest ``Fmi2Slave`` ancestry (any class name works); that
  code over-releases the script's globals once per instantiation, which
  ``BlockSlave.__init_subclass__`` compensates (without it: segfault at the second one).
- getters must return a list of exactly as many values as value references asked for.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import os
import sys
import threading
from operator import itemgetter
from typing import Any, ClassVar
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability
from pythonfmu import __version__ as _pythonfmu_version
from pythonfmu.enums import Fmi2Status
from pythonfmu.variables import Boolean, Integer, Real, String

from components.block import Block, InputError, ParameterError, Var
from components.units import base_unit

#: The pythonfmu version this base was written against.  All pythonfmu FMUs of a process
#: share one ``pythonfmu`` package (the first one imported), so a mismatch is refused
#: loudly instead of running the state and logging hooks against another wrapper.
PYTHONFMU_VERSION = "0.7.0"
if _pythonfmu_version != PYTHONFMU_VERSION:
    raise ImportError(
        f"trackcosim FMU slave base needs pythonfmu {PYTHONFMU_VERSION}, but pythonfmu "
        f"{_pythonfmu_version} is loaded in this process; install pythonfmu=={PYTHONFMU_VERSION}"
    )

#: Version of the dictionary returned by ``_get_fmu_state``.
STATE_FORMAT = 1

_PHASES = ("instantiated", "initialization", "stepping", "terminated")

#: References to the globals of each module defining a BlockSlave subclass; see
#: ``BlockSlave.__init_subclass__``.  Never shrinks (one pointer per instantiation).
_GLOBALS_REFS: list[dict[str, Any]] = []


class InitialOutputError(ValueError):
    """The block's outputs at t0 are not finite for the given parameters and inputs."""


#: Failures of ``fmi2ExitInitializationMode`` caused by the values given (fmi2Error, the
#: instance survives); anything else is a bug (fmi2Fatal).
_BAD_VALUES = (ParameterError, InputError, InitialOutputError)


# -- block code logging -> FMI log messages ----------------------------------------------
#: Per thread: ``(slave, time)`` while a slave runs block code, else absent/None.
_RUNNING = threading.local()
_FMI_STATUS = ((logging.ERROR, Fmi2Status.error), (logging.WARNING, Fmi2Status.warning))


class _BlockLogHandler(logging.Handler):
    """Logs each record through the slave running block code on this thread."""

    def emit(self, record: logging.LogRecord) -> None:
        running = getattr(_RUNNING, "context", None)
        if running is None:  # block code outside an FMI call: the host's logging
            logging.getLogger().handle(record)
            return
        slave, time = running
        status = next((s for level, s in _FMI_STATUS if record.levelno >= level),
                      Fmi2Status.ok)
        when = "" if time is None else f" at t={time!r}"
        try:
            text = record.getMessage()
        except Exception as error:  # a bad format in block code must not kill the call
            text = f"{record.msg!r} (unformattable: {error})"
        slave.log(f"{slave.instance_name}: {record.name}{when}: {text}", status)


def _capture_bundle_logging() -> None:
    """Route the loggers of the bundled packages (``tc_<hash>.*``) to :class:`_BlockLogHandler`.

    Only when this module runs as the bundled ``tc_<hash>.slave_base`` (inside an FMU);
    imported from the repository it leaves logging alone.
    """
    package, _, leaf = __name__.rpartition(".")
    if leaf != "slave_base" or not package.startswith("tc_"):
        return
    logger = logging.getLogger(package)
    if not any(isinstance(h, _BlockLogHandler) for h in logger.handlers):
        logger.addHandler(_BlockLogHandler())
    logger.propagate = False


_capture_bundle_logging()


# -- variables with the attributes pythonfmu does not write --------------------------------
class _Extras:
    """Mixin: extra attributes on the type element; Real start values written exactly."""

    extras: dict[str, str]

    def to_xml(self) -> Element:
        node = super().to_xml()  # type: ignore[misc]
        typed = node[0]
        start = getattr(self, "start", None)
        if isinstance(self, Real) and start is not None:
            typed.set("start", repr(float(start)))  # pythonfmu writes %.16g: not round-trip
        for key, value in self.extras.items():
            typed.set(key, value)
        return node


class _Real(_Extras, Real):
    pass


class _Integer(_Extras, Integer):
    pass


class _Boolean(_Extras, Boolean):
    pass


class _String(_Extras, String):
    pass


_TYPES: dict[str, type] = {"real": _Real, "integer": _Integer, "boolean": _Boolean,
                           "string": _String}
_CONVERT: dict[str, Any] = {"real": float, "integer": int, "boolean": bool, "string": str}
_PLACEHOLDER: dict[str, Any] = {"real": math.nan, "integer": 0, "boolean": False, "string": ""}



def _tuple_getter(names: tuple[str, ...]) -> Any:
    """``d -> (d[n0], d[n1], ...)``, always a tuple (``itemgetter`` of one name is not)."""
    if not names:
        return lambda d: ()
    if len(names) == 1:
        name = names[0]
        return lambda d: (d[name],)
    return itemgetter(*names)


def _block_layout(cls: type[Block]) -> tuple[tuple[str, Var], ...]:
    """Check the block's declarations; return ``(group, var)`` in value-reference order."""
    layout = (*(("parameter", v) for v in cls.PARAMETERS),
              *(("input", v) for v in cls.INPUTS),
              *(("output", v) for v in cls.OUTPUTS))
    names = [v.name for _, v in layout]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise TypeError(f"block {cls.NAME!r}: variable names used twice: {duplicates}")
    inputs = {v.name for v in cls.INPUTS}
    for group, var in layout:
        if group != "parameter" and var.kind != "real":
            raise TypeError(f"block {cls.NAME!r}: signal {var.name!r} must be real")
        if var.kind not in _TYPES:
            raise TypeError(f"block {cls.NAME!r}: {var.name!r} has unknown kind {var.kind!r}")
        unknown = sorted(set(var.depends_on or ()) - inputs) if group == "output" else []
        if unknown:
            raise TypeError(f"block {cls.NAME!r}: output {var.name!r} depends_on names "
                            f"{unknown}, which are not inputs (inputs: {sorted(inputs)})")
    return layout


def _dedupe_sys_path() -> None:
    """pythonfmu prepends the resources folder to ``sys.path`` at every instantiation and
    never removes it: without this, a process that instantiates FMUs over and over grows
    ``sys.path`` (and every later import's search) without bound.  Keep the first copy of
    each entry, and drop FMU resources folders that no longer exist (extracted FMUs that
    their importer has removed)."""
    seen: set[str] = set()
    kept = []
    for entry in sys.path:
        if entry in seen:
            continue
        seen.add(entry)
        if os.path.basename(entry.rstrip("/")) == "resources" and not os.path.isdir(entry):
            continue
        kept.append(entry)
    if len(kept) != len(sys.path):
        sys.path[:] = kept


class BlockSlave(Fmi2Slave):
    """FMI 2.0 CS slave around one :class:`Block`; subclasses set ``block_class`` only.

    Optional class attribute ``variable_step`` (default: ``block_class.CONTINUOUS``) is
    recorded in the model description for the builder
    (``canHandleVariableCommunicationStepSize``).
    """

    block_class: ClassVar[type[Block]]
    variable_step: ClassVar[bool | None] = None
    _layout: ClassVar[tuple[tuple[str, Var], ...]] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        block = getattr(cls, "block_class", None)
        if not (isinstance(block, type) and issubclass(block, Block)):
            raise TypeError(f"{cls.__name__}: set block_class to a Block subclass, got {block!r}")
        cls._layout = _block_layout(block)
        # pythonfmu 0.7.0's findClass, run by every fmi2Instantiate, re-executes the slave
        # script with the module's globals, then Py_DECREFs that dictionary although it
        # holds only a borrowed reference: each instantiation destroys one reference.  A
        # thin script (no functions holding __globals__) loses its globals at the first
        # instantiation and crashes at the second.  That re-execution defines this class
        # again, so keeping one reference per definition here balances the books.
        frame = sys._getframe(1)  # up through ABCMeta.__new__ to the class statement
        while frame is not None and frame.f_globals.get("__name__") != cls.__module__:
            frame = frame.f_back
        if frame is not None:
            _GLOBALS_REFS.append(frame.f_globals)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        _dedupe_sys_path()
        cls = self.block_class
        doc = (cls.__doc__ or "").strip().splitlines()
        self.description = doc[0] if doc else f"trackcosim block {cls.NAME}"
        self._values: list[Any] = []
        self._kinds: list[str] = []
        params, inputs, outputs = [], [], []
        for group, var in self._layout:
            vr = self._register(group, var)
            {"parameter": params, "input": inputs, "output": outputs}[group].append((var.name, vr))
        self._params: tuple[tuple[str, int], ...] = tuple(params)
        self._inputs: tuple[tuple[str, int], ...] = tuple(inputs)
        self._outputs: tuple[tuple[str, int], ...] = tuple(outputs)
        # Inputs and outputs have consecutive value references: read and write slices.
        self._input_names = tuple(name for name, _ in inputs)
        self._first_input, self._first_output = len(params), len(params) + len(inputs)
        self._output_getter = _tuple_getter(tuple(name for name, _ in outputs))
        self._input_set = frozenset(vr for _, vr in inputs)
        self._param_set = frozenset(vr for _, vr in params)
        self._real_set = frozenset(i for i, k in enumerate(self._kinds) if k == "real")
        self._phase = "instantiated"
        self._t0 = 0.0
        self._block: Block | None = None
        self._block_params: dict[str, Any] | None = None
        self._dirty = True
        #: Why the instance cannot step (failed initialization, invalid state), or None.
        self._failure: str | None = None

    def _register(self, group: str, var: Var) -> int:
        vr = len(self._values)
        kind = var.kind if group == "parameter" else "real"
        self._values.append(_CONVERT[kind](var.start))
        self._kinds.append(kind)
        extras: dict[str, str] = {}
        if var.unit and kind == "real":
            extras["unit"] = var.unit
        if group == "parameter" and kind in ("real", "integer"):
            fmt = repr if kind == "real" else lambda x: str(int(x))
            if var.min is not None:
                extras["min"] = fmt(var.min)
            if var.max is not None:
                extras["max"] = fmt(var.max)
        text = var.fmi_description(group)
        options: dict[str, Any] = {
            "parameter": {"causality": Fmi2Causality.parameter,
                          "variability": Fmi2Variability.fixed, "initial": Fmi2Initial.exact},
            "input": {"causality": Fmi2Causality.input,
                      "variability": Fmi2Variability.continuous},
            "output": {"causality": Fmi2Causality.output, "initial": Fmi2Initial.calculated,
                       "variability": Fmi2Variability.continuous if self.block_class.CONTINUOUS
                       else Fmi2Variability.discrete},
        }[group]
        variable = _TYPES[kind](var.name, description=text.strip() or None,
                                getter=lambda: self._values[vr], setter=None, **options)
        variable.extras = extras
        self.register_variable(variable)
        if variable.value_reference != vr:
            raise RuntimeError(f"{var.name}: value reference {variable.value_reference} != {vr}")
        return vr

    # -- logging ----------------------------------------------------------------------------
    def _fail(self, where: str, error: BaseException, status: Fmi2Status) -> None:
        """Log ``error`` (pythonfmu loses exception messages) before it is re-raised."""
        self.log(f"{self.instance_name}: {where}: {type(error).__name__}: {error}", status)

    def _error(self, text: str) -> bool:
        """Log ``text`` with fmi2Error (the call returns fmi2Error); False for ``do_step``."""
        self.log(f"{self.instance_name}: {text}", Fmi2Status.error)
        return False

    # -- FMI calls ---------------------------------------------------------------------------
    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        self._t0 = float(start_time)

    def enter_initialization_mode(self) -> None:
        self._phase = "initialization"
        self._dirty = True

    def exit_initialization_mode(self) -> None:
        if self._dirty or self._block is None:
            try:
                self._build()
            except _BAD_VALUES as error:
                what = ("invalid parameter" if isinstance(error, ParameterError)
                        else "invalid initial value")
                self._block = self._block_params = None
                self._failure = ("the instance is not initialized because "
                                 f"fmi2ExitInitializationMode failed ({what}: {error})")
                self._error(f"fmi2ExitInitializationMode: {what}: {error}; the instance is "
                            "not initialized (fmi2Reset, set valid values and initialize "
                            "again)")
                return
            except Exception as error:
                self._fail("fmi2ExitInitializationMode", error, Fmi2Status.fatal)
                raise
        self._failure = None
        self._phase = "stepping"

    def do_step(self, current_time: float, step_size: float) -> bool:
        block = self._block
        if block is None or self._phase != "stepping" or self._failure is not None:
            if self._failure is not None:
                return self._error(f"fmi2DoStep at t={current_time!r} refused: {self._failure}")
            return self._error(f"fmi2DoStep at t={current_time!r} refused in phase "
                               f"{self._phase!r}; call fmi2ExitInitializationMode first")
        signals = self._values[self._first_input:self._first_output]
        if not (0.0 < step_size < math.inf
                and (math.isfinite(sum(signals)) or all(map(math.isfinite, signals)))):
            bad = ", ".join(f"{n}={v!r}" for n, v in zip(self._input_names, signals, strict=True)
                            if not math.isfinite(v))
            reason = (f"non-finite input(s) {bad}" if bad
                      else f"step size {step_size!r} is not a finite positive number")
            return self._error(f"fmi2DoStep at t={current_time!r}: {reason}; step refused, "
                               "state unchanged")
        inputs = dict(zip(self._input_names, signals, strict=True))
        _RUNNING.context = (self, current_time)
        try:
            block.step(current_time, step_size, inputs)
        except InputError as error:
            return self._error(f"fmi2DoStep at t={current_time!r}: InputError: {error}; "
                               "step refused")
        except Exception as error:
            self._fail(f"fmi2DoStep at t={current_time!r}", error, Fmi2Status.fatal)
            raise
        finally:
            _RUNNING.context = None
        if self._copy_outputs(block):
            return True
        self._failure = (f"the state is invalid since fmi2DoStep from t={current_time!r} over "
                         f"h={step_size!r} produced non-finite output(s) "
                         f"{self._non_finite_outputs()}; restore a saved state "
                         "(fmi2SetFMUstate) or fmi2Reset")
        return self._error(f"fmi2DoStep from t={current_time!r} over h={step_size!r}: "
                           f"non-finite output(s) {self._non_finite_outputs()}; {self._failure}")

    def terminate(self) -> None:
        self._phase = "terminated"

    # -- block construction --------------------------------------------------------------------
    def _build(self) -> None:
        """Construct the block from the parameter values and set the outputs valid at t0."""
        params = {name: self._values[vr] for name, vr in self._params}
        inputs = {name: self._values[vr] for name, vr in self._inputs}
        _RUNNING.context = (self, self._t0)
        try:
            block = self.block_class(**params)
            block.check_inputs(inputs)
            block.initialize(self._t0, inputs)
        finally:
            _RUNNING.context = None
        if not self._copy_outputs(block):
            raise InitialOutputError(f"non-finite initial output(s) "
                                     f"{self._non_finite_outputs()} at t0={self._t0!r}")
        self._block, self._block_params, self._dirty = block, params, False

    def _copy_outputs(self, block: Block) -> bool:
        """Copy the block's outputs to the variables; True if they are all finite."""
        new = self._output_getter(block.outputs)
        self._values[self._first_output:] = new
        # sum() is the fast test; a finite sum that overflowed is re-checked one by one.
        return math.isfinite(sum(new)) or all(map(math.isfinite, new))

    def _non_finite_outputs(self) -> str:
        return ", ".join(f"{n}={self._values[vr]!r}" for n, vr in self._outputs
                         if not math.isfinite(self._values[vr]))

    # -- variable access (fast paths; value reference = list index) ---------------------------
    def get_real(self, vrs: list[int]) -> list[float]:
        if self._dirty and self._phase == "initialization":
            # Initial unknowns are readable in initialization mode: compute them from the
            # current parameters and inputs.  A failure here is reported (logged and
            # raised) by fmi2ExitInitializationMode, which rebuilds.
            try:
                self._build()
            except Exception:
                self._block, self._dirty = None, False
        if not self._real_set.issuperset(vrs):
            return self._bad_access("get", vrs, "real")
        values = self._values
        return [values[vr] for vr in vrs]

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        if self._phase == "stepping" and self._input_set.issuperset(vrs):
            stored = self._values
            for vr, value in zip(vrs, values, strict=True):
                stored[vr] = value
            return
        self._set(vrs, values, "real")

    def get_integer(self, vrs: list[int]) -> list[int]:
        return self._get(vrs, "integer")

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        return self._get(vrs, "boolean")

    def get_string(self, vrs: list[int]) -> list[str]:
        return self._get(vrs, "string")

    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self._set(vrs, values, "integer")

    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self._set(vrs, values, "boolean")

    def set_string(self, vrs: list[int], values: list[str]) -> None:
        self._set(vrs, values, "string")

    def _get(self, vrs: list[int], kind: str) -> list[Any]:
        if any(vr >= len(self._kinds) or self._kinds[vr] != kind for vr in vrs):
            return self._bad_access("get", vrs, kind)
        return [self._values[vr] for vr in vrs]

    def _set(self, vrs: list[int], values: list[Any], kind: str) -> None:
        settable = self._input_set if self._phase in ("stepping", "terminated") else (
            self._input_set | self._param_set)
        if any(vr not in settable or self._kinds[vr] != kind for vr in vrs):
            self._bad_access("set", vrs, kind)
            return
        for vr, value in zip(vrs, values, strict=True):
            self._values[vr] = _CONVERT[kind](value)
        self._dirty = True

    def _bad_access(self, action: str, vrs: list[int], kind: str) -> list[Any]:
        """Log the refused access (fmi2Error); return placeholders for a getter.

        Nothing is set (not even the acceptable values of the call); a getter returns NaN,
        0, false or "" for every value reference asked for (pythonfmu reads exactly that
        many).
        """
        names = {vr: v.name for vr, v in self.vars.items()}
        details = []
        for vr in vrs:
            if vr not in names:
                details.append(f"{vr} (no such value reference)")
            elif self._kinds[vr] != kind:
                details.append(f"{names[vr]!r} (is {self._kinds[vr]}, not {kind})")
            elif action == "set":
                group = "an output" if vr not in self._param_set | self._input_set else (
                    "a fixed parameter; set it before fmi2ExitInitializationMode")
                details.append(f"{names[vr]!r} ({group})")
        function = f"fmi2{action.capitalize()}{kind.capitalize()}"
        self._error(f"{function} in phase {self._phase!r} "
                    f"refused for {', '.join(details)}")
        return [_PLACEHOLDER[kind]] * len(vrs)

    # -- FMU state: every variable value plus the block's whole internal state ---------------
    def _get_fmu_state(self) -> dict[str, Any]:
        state = {
            "format": STATE_FORMAT,
            "block": self.block_class.NAME,
            "variables": [v.name for v in self.vars.values()],
            "phase": self._phase,
            "t0": self._t0,
            "dirty": self._dirty,
            "values": self._values,
            "block_state": None if self._block is None else self._block.get_state(),
        }
        try:
            # A snapshot, normalised exactly as serialisation will normalise it, so that
            # restoring from memory and from bytes are the same operation.
            return json.loads(json.dumps(state))
        except (TypeError, ValueError) as error:
            self._fail(f"fmi2GetFMUstate: {self.block_class.__name__}.get_state() must "
                       "return JSON-serialisable data (no numpy arrays)", error, Fmi2Status.fatal)
            raise

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        names = [v.name for v in self.vars.values()]
        if not isinstance(state, dict) or (
                state.get("format") != STATE_FORMAT or state.get("variables") != names
                or state.get("phase") not in _PHASES):
            given = state if isinstance(state, dict) else {}
            self._error(f"fmi2SetFMUstate: the state is not from this FMU "
                        f"(block {given.get('block')!r}, format {given.get('format')!r}; "
                        f"expected block {self.block_class.NAME!r}, format {STATE_FORMAT}); "
                        "state unchanged")
            return
        try:
            self._values = list(state["values"])
            self._phase, self._t0, self._dirty = state["phase"], state["t0"], state["dirty"]
            self._failure = None
            block_state = state["block_state"]
            if block_state is None:
                self._block = self._block_params = None
                return
            params = {name: self._values[vr] for name, vr in self._params}
            if self._block is None or self._block_params != params:
                self._block, self._block_params = self.block_class(**params), params
            # A copy: the block may keep and mutate what it is given, and the same saved
            # state can be restored again.
            self._block.set_state(copy.deepcopy(block_state))
        except Exception as error:
            self._fail("fmi2SetFMUstate", error, Fmi2Status.fatal)
            raise

    @staticmethod
    def _fmu_state_to_bytes(state: dict[str, Any]) -> bytes:
        return json.dumps(state, separators=(",", ":")).encode("utf-8")

    # -- model description ------------------------------------------------------------------------
    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        """pythonfmu's description plus units, dependencies, initial unknowns, annotations."""
        root = super().to_xml(model_options or {})
        cls = self.block_class
        index = {v.get("name"): str(i) for i, v in
                 enumerate(root.find("ModelVariables"), start=1)}

        units = sorted({v.unit for _, v in self._layout if v.unit})
        if units:
            definitions = Element("UnitDefinitions")
            for unit in units:
                node = SubElement(definitions, "Unit", name=unit)
                exponents = base_unit(unit)
                if exponents is not None:
                    SubElement(node, "BaseUnit", {b: str(e) for b, e in exponents.items()})
            root.insert(list(root).index(root.find("CoSimulation")) + 1, definitions)

        annotations = Element("VendorAnnotations")
        tool = SubElement(annotations, "Tool", name="trackcosim")
        variable_step = cls.CONTINUOUS if self.variable_step is None else self.variable_step
        SubElement(tool, "Block", name=cls.NAME, blockClass=f"{cls.__module__}.{cls.__qualname__}",
                   continuous=str(cls.CONTINUOUS).lower(),
                   variableStep=str(bool(variable_step)).lower())
        root.insert(list(root).index(root.find("ModelVariables")), annotations)

        structure = root.find("ModelStructure")
        structure.clear()
        if not cls.OUTPUTS:
            return root  # the schema allows no empty Outputs/InitialUnknowns element
        outputs = SubElement(structure, "Outputs")
        initial = SubElement(structure, "InitialUnknowns")
        parameters = [index[v.name] for g, v in self._layout if g == "parameter"]
        for group, var in self._layout:
            if group != "output":
                continue
            direct = [index[name] for name in (var.depends_on or ())]
            SubElement(outputs, "Unknown", index=index[var.name],
                       dependencies=" ".join(sorted(direct, key=int)))
            # At t0 an output may use the parameters, the inputs it depends on directly and
            # those the block declares for initialization (Block.INITIAL_DEPENDS_ON).
            at_t0 = set(direct + parameters) | {
                index[name] for name in cls.INITIAL_DEPENDS_ON.get(var.name, ())}
            SubElement(initial, "Unknown", index=index[var.name],
                       dependencies=" ".join(sorted(at_t0, key=int)))
        return root
