"""``trackcosim check PATH.fmu``: what an FMU is, whether it conforms, whether it fits.

:func:`check_fmu` reads any FMU (FMI 1.0, 2.0 or 3.0; the archive is inspected before
anything is extracted) and returns a :class:`CheckReport`: FMI version, kind (CS/ME),
platforms with binaries, capabilities, variables with causality and unit, what the
archive contains (native binaries, Python code, C sources), the results of
``fmpy validate`` and of ``fmutool -check`` (fmu-manipulation-toolbox), and -- against one
of our components -- the comparison with the interface contract of ``fmus/README.md``.

The contract of a component (:func:`contract`) is derived from its block's declarations
(``components.scenario.BLOCKS``) and the connections of every case:

- FMI 2.0, Co-Simulation, a binary for this platform (``binaries/linux64/<id>.so``);
- every parameter (the SSP sets all of them), every input, and every output that a case
  connects, with the same name, causality, type and unit (a problem if not);
- the other outputs are recorded (results, metrics, figures): missing is a warning;
- no further input (nothing would feed it).

:func:`check_replacements` is what the FMI engine calls before anything is loaded, for
``trackcosim run --replace NAME=PATH.fmu``; it raises one
:class:`~orchestrator.errors.SystemStructureError` listing every mismatch and what the
contract expects.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import stat
import zipfile
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from .errors import SystemStructureError

__all__ = [
    "CheckReport",
    "Contract",
    "FmuDescription",
    "check_against_contract",
    "check_fmu",
    "check_replacements",
    "contract",
    "describe",
    "register",
]

log = logging.getLogger(__name__)

#: Decompressed size limit relative to the archive size (as ``orchestrator.ssp``).
MAX_RATIO = 100.0
MAX_MD_BYTES = 64 * 1024 * 1024

_FMI2_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
_FMI3_TYPES = {"Float64": "Real", "Float32": "Real", "Int8": "Integer", "UInt8": "Integer",
               "Int16": "Integer", "UInt16": "Integer", "Int32": "Integer",
               "UInt32": "Integer", "Int64": "Integer", "UInt64": "Integer",
               "Boolean": "Boolean", "String": "String", "Enumeration": "Enumeration",
               "Binary": "Binary", "Clock": "Clock"}
_KIND_TYPE = {"real": "Real", "integer": "Integer", "boolean": "Boolean", "string": "String"}
_FMI3_PLATFORM = {"linux64": "x86_64-linux", "win64": "x86_64-windows",
                  "darwin64": "x86_64-darwin", "linux32": "x86-linux", "win32": "x86-windows"}
_SUFFIX = {"linux": ".so", "win": ".dll", "darwin": ".dylib"}


def _this_platform() -> str:
    import fmpy

    return fmpy.platform


# ---------------------------------------------------------------------------------------
# reading any FMU without extracting it
# ---------------------------------------------------------------------------------------


@dataclass
class VariableInfo:
    name: str
    causality: str
    variability: str
    type: str  # FMI 2.0 names: Real, Integer, Boolean, String, Enumeration (3.0 mapped)
    unit: str = ""
    start: str | None = None
    declared_type: str = ""  # the type as written (Float64, Real, ...)


@dataclass
class FmuDescription:
    """What the archive and its ``modelDescription.xml`` say, read defensively."""

    path: str
    size: int
    sha256: str
    files: list[tuple[str, int]]
    unsafe: list[str]
    fmi_version: str = ""
    model_name: str = ""
    guid: str = ""
    generation_tool: str = ""
    kinds: dict[str, dict[str, str]] = field(default_factory=dict)  # kind -> attributes
    variables: list[VariableInfo] = field(default_factory=list)
    default_experiment: dict[str, str] = field(default_factory=dict)
    read_error: str = ""

    @property
    def platforms(self) -> dict[str, list[str]]:
        """Platform folder -> files under ``binaries/<platform>/``."""
        out: dict[str, list[str]] = {}
        for name, _ in self.files:
            parts = PurePosixPath(name).parts
            if len(parts) >= 3 and parts[0] == "binaries":
                out.setdefault(parts[1], []).append("/".join(parts[2:]))
        return out

    @property
    def python_files(self) -> list[str]:
        return [n for n, _ in self.files if n.startswith("resources/") and n.endswith(".py")]

    @property
    def is_pythonfmu(self) -> bool:
        return any(n == "resources/slavemodule.txt" for n, _ in self.files)

    @property
    def source_files(self) -> list[str]:
        return [n for n, _ in self.files if n.startswith("sources/")]

    @property
    def model_identifiers(self) -> dict[str, str]:
        return {k: a.get("modelIdentifier", "") for k, a in self.kinds.items()}

    def variable(self, name: str) -> VariableInfo | None:
        for v in self.variables:
            if v.name == name:
                return v
        return None

    def binary_for(self, platform: str, kind: str = "CoSimulation") -> str | None:
        """The binary a tool would load for ``kind`` on ``platform``, if present."""
        ident = self.model_identifiers.get(kind)
        if not ident:
            return None
        os_name = next((k for k in _SUFFIX if platform.startswith(k)), "linux")
        folders = [platform]
        if self.fmi_version.startswith("3"):
            folders = [_FMI3_PLATFORM.get(platform, platform)]
        names = {n for n, _ in self.files}
        for folder in folders:
            candidate = f"binaries/{folder}/{ident}{_SUFFIX[os_name]}"
            if candidate in names:
                return candidate
        return None


def _unsafe_entries(infos: list[zipfile.ZipInfo], archive_size: int) -> list[str]:
    bad = []
    for info in infos:
        name = info.filename
        if "\\" in name or name.startswith("/") or (len(name) > 1 and name[1] == ":"):
            bad.append(f"entry '{name}': absolute path or backslash")
        elif ".." in PurePosixPath(name).parts:
            bad.append(f"entry '{name}': '..' in the path")
        elif stat.S_ISLNK(info.external_attr >> 16):
            bad.append(f"entry '{name}': symbolic link")
    declared = sum(i.file_size for i in infos)
    if declared > MAX_RATIO * max(archive_size, 1):
        bad.append(f"decompressed size {declared} bytes exceeds {MAX_RATIO:g} x the archive "
                   f"size ({archive_size} bytes): a possible zip bomb")
    return bad


def _parse_xml(data: bytes):
    from defusedxml.ElementTree import fromstring

    return fromstring(data)


def describe(path: Path) -> FmuDescription:
    """Read the archive listing and ``modelDescription.xml`` of any FMU (FMI 1.0-3.0).

    Never extracts anything and never loads a binary.  Raises ``FileNotFoundError`` for
    a missing file; every other defect is in :attr:`FmuDescription.read_error` /
    :attr:`FmuDescription.unsafe`.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    data = path.read_bytes()
    desc = FmuDescription(path=str(path), size=len(data),
                          sha256=hashlib.sha256(data).hexdigest(), files=[], unsafe=[])
    try:
        zf = zipfile.ZipFile(path)
    except zipfile.BadZipFile as exc:
        desc.read_error = f"not a zip archive ({exc}); an FMU is a zip file"
        return desc
    with zf:
        infos = zf.infolist()
        desc.files = [(i.filename, i.file_size) for i in infos if not i.is_dir()]
        desc.unsafe = _unsafe_entries(infos, len(data))
        try:
            info = zf.getinfo("modelDescription.xml")
        except KeyError:
            desc.read_error = "no modelDescription.xml at the root of the archive"
            return desc
        if info.file_size > MAX_MD_BYTES:
            desc.read_error = (f"modelDescription.xml is {info.file_size} bytes, more than "
                               f"{MAX_MD_BYTES} (refused)")
            return desc
        try:
            raw = zf.read(info)
        except (zipfile.BadZipFile, OSError, EOFError) as exc:
            desc.read_error = f"modelDescription.xml is corrupt ({exc})"
            return desc
    try:
        root = _parse_xml(raw)
    except Exception as exc:  # ParseError, DefusedXmlException
        desc.read_error = f"modelDescription.xml cannot be parsed ({type(exc).__name__}: {exc})"
        return desc
    _read_description(root, desc)
    return desc


def _read_description(root, desc: FmuDescription) -> None:
    if root.tag != "fmiModelDescription":
        desc.read_error = f"root element is <{root.tag}>, expected <fmiModelDescription>"
        return
    version = root.get("fmiVersion", "")
    desc.fmi_version = version
    desc.model_name = root.get("modelName", "")
    desc.guid = root.get("guid") or root.get("instantiationToken") or ""
    desc.generation_tool = root.get("generationTool", "")
    if version.startswith("1.") and root.find("CoSimulation") is None and root.find(
            "ModelExchange") is None:
        impl = root.find("Implementation")
        kind = "CoSimulation" if impl is not None else "ModelExchange"
        attrs = {"modelIdentifier": root.get("modelIdentifier", "")}
        if impl is not None:
            for cap in impl.iter("Capabilities"):
                attrs.update(cap.attrib)
        desc.kinds[kind] = attrs
    else:  # FMI 2.0 / 3.0 (and files that only claim another version)
        for kind in ("CoSimulation", "ModelExchange", "ScheduledExecution"):
            el = root.find(kind)
            if el is not None:
                desc.kinds[kind] = dict(el.attrib)
    de = root.find("DefaultExperiment")
    if de is not None:
        desc.default_experiment = dict(de.attrib)
    units = {}
    for simple in root.iter("SimpleType"):  # FMI 1.0/2.0 declared types
        for child in simple:
            if child.get("unit"):
                units[simple.get("name", "")] = child.get("unit")
    types = root.find("TypeDefinitions")
    if types is not None:  # FMI 3.0 declared types
        for child in types:
            if child.get("unit"):
                units[child.get("name", "")] = child.get("unit")
    variables = root.find("ModelVariables")
    if variables is None:
        return
    if version.startswith("3") and variables.find("ScalarVariable") is None:
        for el in variables:
            t = _FMI3_TYPES.get(el.tag, el.tag)
            desc.variables.append(VariableInfo(
                name=el.get("name", ""), causality=el.get("causality", "local"),
                variability=el.get("variability", ""), type=t,
                unit=el.get("unit") or units.get(el.get("declaredType", ""), ""),
                start=el.get("start"), declared_type=el.tag))
        return
    for sv in variables.iter("ScalarVariable"):
        typed = next((c for c in sv if c.tag in _FMI2_TYPES), None)
        t = typed.tag if typed is not None else "?"
        causality = sv.get("causality", "local")
        variability = sv.get("variability", "")
        if version.startswith("1."):  # FMI 1.0: parameters are a variability
            if variability == "parameter" and causality in ("internal", ""):
                causality = "parameter"
            causality = {"internal": "local", "none": "local"}.get(causality, causality)
        unit = ""
        start = None
        if typed is not None:
            unit = typed.get("unit") or units.get(typed.get("declaredType", ""), "")
            start = typed.get("start")
        desc.variables.append(VariableInfo(name=sv.get("name", ""), causality=causality,
                                           variability=variability, type=t, unit=unit,
                                           start=start, declared_type=t))


# ---------------------------------------------------------------------------------------
# the contract
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ContractVariable:
    name: str
    causality: str
    type: str
    unit: str
    description: str
    required: bool  # connected or parameterised by the system
    why: str  # "connected", "set by every case", "recorded"

    def text(self) -> str:
        unit = f" [{self.unit}]" if self.unit and self.type == "Real" else ""
        return f"{self.causality} '{self.name}' ({self.type}{unit}: {self.description})"


@dataclass(frozen=True)
class Contract:
    component: str
    fmu_name: str
    variables: tuple[ContractVariable, ...]

    def by_name(self) -> dict[str, ContractVariable]:
        return {v.name: v for v in self.variables}

    def summary(self) -> str:
        groups = []
        for causality in ("parameter", "input", "output"):
            names = []
            for v in self.variables:
                if v.causality != causality:
                    continue
                unit = f" [{v.unit}]" if v.unit and v.type == "Real" else ""
                names.append(f"{v.name}{unit}" + ("" if v.required else " (recorded only)"))
            groups.append(f"{causality}s: {', '.join(names) or 'none'}")
        return (f"the contract of '{self.component}' (fmus/README.md, table "
                f"`{self.fmu_name}`): FMI 2.0 Co-Simulation with a binary for "
                f"{_this_platform()}; " + "; ".join(groups))


def contract(component: str) -> Contract:
    """The interface contract of one of our components (``plant``, ``controller``...)."""
    from components.scenario import BLOCKS, CASES, connections

    if component not in BLOCKS:
        raise ValueError(f"no contract for component '{component}'; components with a "
                         f"contract: {', '.join(BLOCKS)}")
    block = BLOCKS[component]
    connected = set()
    for case in CASES.values():
        for c in connections(case.slip_source):
            if c.src == component:
                connected.add(c.src_var)
            if c.dst == component:
                connected.add(c.dst_var)
    variables = []
    for v in block.PARAMETERS:
        variables.append(ContractVariable(v.name, "parameter", _KIND_TYPE[v.kind], v.unit,
                                          v.description, True, "set by every case"))
    for v in block.INPUTS:
        variables.append(ContractVariable(v.name, "input", "Real", v.unit, v.description,
                                          True, "connected"))
    for v in block.OUTPUTS:
        required = v.name in connected
        variables.append(ContractVariable(v.name, "output", "Real", v.unit, v.description,
                                          required, "connected" if required else "recorded"))
    return Contract(component, f"trackcosim_{component}", tuple(variables))


def _as_description(model: Any) -> FmuDescription:
    if isinstance(model, FmuDescription):
        return model
    if isinstance(model, str | Path):
        return describe(Path(model))
    # an orchestrator.fmu.ModelInfo
    return describe(Path(model.path))


def check_against_contract(model: Any, component: str) -> tuple[list[str], list[str]]:
    """``(problems, warnings)`` of an FMU against the contract of ``component``.

    ``model`` is a path, an :class:`FmuDescription` or an ``orchestrator.fmu.ModelInfo``
    (its ``path`` is read).  Each problem names what the FMU has and what the contract
    expects.
    """
    desc = _as_description(model)
    spec = contract(component)
    problems: list[str] = []
    warnings: list[str] = []
    if desc.read_error:
        return [f"cannot read the FMU: {desc.read_error}"], warnings
    if desc.unsafe:
        problems += [f"unsafe archive: {u}" for u in desc.unsafe]
    if desc.fmi_version != "2.0":
        problems.append(f"FMI version is '{desc.fmi_version}'; the contract expects FMI 2.0 "
                        "(fmiVersion=\"2.0\"): export the model as an FMI 2.0 FMU")
    kinds = list(desc.kinds)
    if "CoSimulation" not in desc.kinds:
        problems.append(f"the FMU is {' and '.join(kinds) or 'of no kind'} only; the "
                        "contract expects Co-Simulation (a <CoSimulation> element): export "
                        "it for co-simulation")
    else:
        attrs = desc.kinds["CoSimulation"]
        platform = _this_platform()
        if desc.binary_for(platform) is None:
            have = ", ".join(f"{p} ({', '.join(f)})" for p, f in desc.platforms.items())
            ident = attrs.get("modelIdentifier", "?")
            expected = (f"binaries/{platform}/{ident}.so" if not desc.fmi_version.startswith(
                "3") else f"binaries/{_FMI3_PLATFORM.get(platform, platform)}/{ident}.so")
            problems.append(f"no binary for this platform: the contract expects {expected}; "
                            f"the FMU has {have or 'no binaries at all'}")
        if attrs.get("needsExecutionTool") == "true":
            warnings.append("needsExecutionTool=\"true\": the FMU needs its exporting tool "
                            "installed, which trackcosim cannot provide")
        if attrs.get("canBeInstantiatedOnlyOncePerProcess") == "true":
            warnings.append("canBeInstantiatedOnlyOncePerProcess=\"true\": cases run one "
                            "after the other; sweeps need one process per run")
    have = {v.name: v for v in desc.variables}
    known = spec.by_name()
    for cv in spec.variables:
        var = have.get(cv.name)
        if var is None:
            from .fmu import close_matches

            # the likely rename: a variable of the same causality the contract lacks
            unexpected = [v.name for v in desc.variables
                          if v.causality == cv.causality and v.name not in known]
            hint = close_matches(cv.name, unexpected) + [
                u for u in unexpected if u not in close_matches(cv.name, unexpected)
                and (cv.name.lower() in u.lower() or u.lower() in cv.name.lower())]
            text = (f"{cv.causality} '{cv.name}' is missing; the contract expects "
                    f"{cv.text()}" + (f"; the FMU has {', '.join(map(repr, hint))}"
                                      if hint else ""))
            if cv.required:
                problems.append(text + f" ({cv.why})")
            else:
                warnings.append(text + " (recorded only: its column, and the metrics and "
                                "figures that use it, will be missing)")
            continue
        mismatches = []
        if var.causality != cv.causality:
            mismatches.append(f"causality '{var.causality}'")
        if var.type != cv.type:
            mismatches.append(f"type {var.declared_type or var.type}")
        if cv.type == "Real" and var.type == "Real":
            if var.unit and cv.unit and var.unit != cv.unit:
                mismatches.append(f"unit '{var.unit}'")
            elif not var.unit and cv.unit:
                warnings.append(f"{cv.causality} '{cv.name}' declares no unit; the contract "
                                f"expects '{cv.unit}' (not checked)")
        if mismatches:
            problems.append(f"'{cv.name}' has {', '.join(mismatches)}; the contract expects "
                            f"{cv.text()}")
    for var in desc.variables:
        if var.causality == "input" and var.name not in known:
            problems.append(f"input '{var.name}' is not in the contract: nothing in the "
                            f"system would feed it (the contract's inputs: "
                            + ", ".join(v.name for v in spec.variables
                                        if v.causality == "input") + ")")
    return problems, warnings


def check_replacements(replace: Mapping[str, Path]) -> None:
    """Check every ``--replace NAME=PATH`` against the contract of ``NAME``; raise if bad.

    Components without a contract (not one of ours) and files that cannot be read at all
    (the model-description reader reports those) are left to the system check.

    Raises
    ------
    SystemStructureError
        Listing, per component, every mismatch and what the contract expects.
    """
    from components.scenario import BLOCKS

    problems = []
    for name, path in replace.items():
        if name not in BLOCKS or not Path(path).is_file():
            continue
        desc = describe(Path(path))
        if desc.read_error:
            continue
        found, _ = check_against_contract(desc, name)
        if found:
            problems += [f"--replace {name}={path}: {p}" for p in found]
            problems.append(f"--replace {name}={path}: {contract(name).summary()}; "
                            f"'trackcosim check {path} --against {name}' shows the details")
    if problems:
        raise SystemStructureError(problems, source="the replacement FMUs")


# ---------------------------------------------------------------------------------------
# conformance tools
# ---------------------------------------------------------------------------------------


def fmpy_problems(path: Path) -> list[str]:
    """``fmpy validate``: the problems fmpy.validation.validate_fmu reports."""
    from fmpy.validation import validate_fmu

    try:
        return [str(p) for p in validate_fmu(str(path))]
    except Exception as exc:  # fmpy raises bare exceptions for unreadable files
        return [f"fmpy could not validate the FMU: {type(exc).__name__}: {exc}"]


class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.records: list[tuple[str, str]] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append((record.levelname, record.getMessage()))


def fmutool_findings(path: Path) -> tuple[list[str], list[str]]:
    """``fmutool -check`` (every checker of fmu-manipulation-toolbox): (errors, warnings)."""
    try:
        from fmu_manipulation_toolbox.checker import get_checkers
        from fmu_manipulation_toolbox.operations import FMU, FMUError
    except ImportError:
        return [], ["fmutool not run: fmu-manipulation-toolbox is not installed (the "
                    "'interop' extra)"]
    logger = logging.getLogger("fmu_manipulation_toolbox")
    handler, propagate = _Collect(), logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        with FMU(str(path)) as fmu:
            for checker in get_checkers():
                fmu.apply_operation(checker(), None)
    except FMUError as exc:
        handler.records.append(("ERROR", str(exc)))
    except Exception as exc:  # a checker crashing on a broken file
        handler.records.append(("ERROR", f"fmutool failed: {type(exc).__name__}: {exc}"))
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate
    errors = [m for level, m in handler.records if level in ("ERROR", "CRITICAL")]
    warnings = [m for level, m in handler.records if level == "WARNING"]
    return errors, warnings


# ---------------------------------------------------------------------------------------
# the report
# ---------------------------------------------------------------------------------------


@dataclass
class CheckReport:
    description: FmuDescription
    platform: str
    fmpy: list[str] = field(default_factory=list)
    fmutool_errors: list[str] = field(default_factory=list)
    fmutool_warnings: list[str] = field(default_factory=list)
    component: str | None = None
    contract_problems: list[str] = field(default_factory=list)
    contract_warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def problems(self) -> list[str]:
        d = self.description
        out = []
        if d.read_error:
            out.append(f"cannot read the FMU: {d.read_error}")
        out += [f"unsafe archive: {u}" for u in d.unsafe]
        out += [f"fmpy validate: {p}" for p in self.fmpy]
        out += [f"fmutool -check: {p}" for p in self.fmutool_errors]
        out += [f"contract of '{self.component}': {p}" for p in self.contract_problems]
        return out

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        d = self.description
        data["summary"] = {"platforms": d.platforms, "python_code": d.python_files,
                           "sources": d.source_files, "problems": self.problems,
                           "ok": self.ok}
        return data

    def text(self) -> str:
        d = self.description
        lines = [f"FMU {d.path}", f"  size {d.size} bytes, SHA-256 {d.sha256}"]
        if d.read_error:
            lines.append(f"  cannot be read: {d.read_error}")
        else:
            lines += [
                f"  FMI version {d.fmi_version or '?'}; model '{d.model_name}'; "
                f"GUID {d.guid or '-'}",
                f"  generated by {d.generation_tool or '(not stated)'}",
                "  kind: " + (", ".join(
                    f"{'CS' if k == 'CoSimulation' else 'ME' if k == 'ModelExchange' else k}"
                    f" ({k}, modelIdentifier '{a.get('modelIdentifier', '')}')"
                    for k, a in d.kinds.items()) or "none declared"),
            ]
            cs = d.kinds.get("CoSimulation") or d.kinds.get("ModelExchange") or {}
            caps = [k for k in ("needsExecutionTool", "canHandleVariableCommunicationStepSize",
                                "canGetAndSetFMUstate", "canSerializeFMUstate",
                                "canBeInstantiatedOnlyOncePerProcess",
                                "providesDirectionalDerivative",
                                "canNotUseMemoryManagementFunctions")]
            lines.append("  capabilities: " + ", ".join(
                f"{k}={cs.get(k, 'false (default)')}" for k in caps))
            if d.default_experiment:
                lines.append("  default experiment: " + ", ".join(
                    f"{k}={v}" for k, v in d.default_experiment.items()))
        lines.append("")
        lines.append("Binaries and code")
        plats = d.platforms
        for platform, files in plats.items():
            mark = " (this platform)" if platform in (
                self.platform, _FMI3_PLATFORM.get(self.platform)) else ""
            lines.append(f"  binaries/{platform}/{mark}: {', '.join(files)}")
        if not plats:
            lines.append("  no native binaries")
        here = d.binary_for(self.platform) or d.binary_for(self.platform, "ModelExchange")
        lines.append(f"  runs on this platform ({self.platform}): "
                     + (f"yes, {here}" if here else "no binary for it"))
        if d.python_files or d.is_pythonfmu:
            lines.append(f"  Python code: {len(d.python_files)} files under resources/ "
                         + ("(a pythonfmu FMU: its binary runs this code in the host's "
                            "Python interpreter)" if d.is_pythonfmu else ""))
        if d.source_files:
            lines.append(f"  C sources: {', '.join(f.split('/', 1)[1] for f in d.source_files)}")
        lines.append("  An FMU is native code: loading it, in any tool, runs its binaries "
                     "with your user's rights (files, network, processes)"
                     + (", and they run its Python code with the same rights"
                        if d.is_pythonfmu else "")
                     + ". Only load FMUs from sources you trust.")
        lines.append("")
        lines.append(f"Contents ({len(d.files)} files, "
                     f"{sum(s for _, s in d.files)} bytes uncompressed)")
        for name, size in d.files:
            lines.append(f"  {size:>10}  {name}")
        if d.variables:
            lines.append("")
            lines.append(f"Variables ({len(d.variables)})")
            width = max(len(v.name) for v in d.variables)
            for v in d.variables:
                unit = f"[{v.unit}]" if v.unit else ""
                start = f" start={v.start}" if v.start is not None else ""
                lines.append(f"  {v.name:<{width}}  {v.causality:<11} {v.variability:<10} "
                             f"{v.declared_type or v.type:<8} {unit}{start}")
        lines.append("")
        lines.append("fmpy validate: " + ("no problem" if not self.fmpy else
                                          f"{len(self.fmpy)} problem(s)"))
        lines += [f"  - {p}" for p in self.fmpy]
        lines.append("fmutool -check: " + ("no problem" if not self.fmutool_errors else
                                           f"{len(self.fmutool_errors)} error(s)"))
        lines += [f"  - {p}" for p in self.fmutool_errors]
        lines += [f"  warning: {w}" for w in self.fmutool_warnings]
        if self.component:
            lines.append("")
            lines.append(f"Contract of '{self.component}': " + (
                "met" if not self.contract_problems else
                f"{len(self.contract_problems)} mismatch(es)"))
            lines += [f"  - {p}" for p in self.contract_problems]
            lines += [f"  warning: {w}" for w in self.contract_warnings]
            if self.contract_problems:
                lines.append(f"  ({contract(self.component).summary()})")
        lines += [f"note: {n}" for n in self.notes]
        lines.append("")
        problems = self.problems
        lines.append("Result: " + ("no problem" if not problems else
                                   f"{len(problems)} problem(s)"))
        return "\n".join(lines)


def check_fmu(path: Path, against: str | None = None) -> CheckReport:
    """Describe and check the FMU at ``path`` (against a component's contract if given)."""
    path = Path(path)
    desc = describe(path)
    report = CheckReport(description=desc, platform=_this_platform(), component=against)
    if desc.read_error:
        return report
    if desc.unsafe:
        report.notes.append("fmpy and fmutool were not run: the archive is unsafe to open")
    else:
        report.fmpy = fmpy_problems(path)
        report.fmutool_errors, report.fmutool_warnings = fmutool_findings(path)
    if against is not None:
        report.contract_problems, report.contract_warnings = check_against_contract(
            desc, against)
    return report


# ---------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------


def register(subparsers) -> None:
    """Add ``trackcosim check`` (a plug-in of ``orchestrator.cli``)."""
    from components.scenario import BLOCKS

    p = subparsers.add_parser(
        "check", help="check an FMU: FMI conformance, contents, and a component's contract",
        description="Describe an FMU (FMI version, kind, platforms, capabilities, variables, "
                    "contents), run fmpy validate and fmutool -check on it, and with "
                    "--against compare it with the interface contract of one of our "
                    "components (fmus/README.md). Exit status 0: no problem; 1: problems.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("fmu", type=Path, help="the .fmu file")
    p.add_argument("--against", choices=list(BLOCKS), metavar="COMPONENT",
                   help=f"compare with the contract of a component ({', '.join(BLOCKS)})")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(handler=cmd_check)


def cmd_check(args) -> int:
    if not Path(args.fmu).is_file():
        raise FileNotFoundError(f"{args.fmu}: no such file; give the path of an .fmu file")
    report = check_fmu(args.fmu, args.against)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2, default=str))
    else:
        print(report.text())
    return 0 if report.ok else 1
