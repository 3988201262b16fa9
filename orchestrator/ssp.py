"""Read and write SSP 1.0 archives (System Structure and Parameterization).

Layout written by :func:`write_ssp`::

    SystemStructure.ssd      the default variant
    <variant>.ssd            one per other variant (SSP variants live at the archive root)
    resources/<model>.fmu    every FMU once, however many components/variants use it

Each SSD holds the components with their connectors (every input, output and parameter
of the FMU, typed, with units), the parameter values as an inline
``ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/ssv:ParameterSet``, the
connections, the unit definitions the FMUs declare, and ``ssd:DefaultExperiment``
(``startTime``/``stopTime``) with two annotations:

- ``<ssc:Annotation type="com.opensimulationplatform">``:
  ``<osp:Algorithm><osp:FixedStepAlgorithm baseStepSize="h"/></osp:Algorithm>`` with
  ``xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations"`` -- what libcosim's
  SSP parser reads (it matches the literal ``ssd:``/``osp:`` prefixes, so those are fixed);
- ``<ssc:Annotation type="org.trackcosim.master">``:
  ``<tc:Master variant=".." stepSize="..">`` with an optional
  ``<tc:Order><tc:Component name=".."/>...</tc:Order>`` (the Gauss-Seidel order), where
  ``xmlns:tc="urn:org.trackcosim:ssp:master:1"``.

Why not ``fmpy.ssp.ssd.read_ssd``: it only opens ``SystemStructure.ssd`` (no variants),
ignores ``DefaultExperiment`` and every annotation (so no step size), returns parameter
values as untyped strings and parses with an lxml parser that resolves entities.  The
reader here is small, namespace-aware, refuses DTDs/entities (defusedxml) and reports
errors with file and line.  fmpy's bundled SSP XSDs are used in the tests to check that
what we write is schema-valid.
"""

from __future__ import annotations

import logging
import math
import os
import re
import shutil
import stat
import tempfile
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path, PurePosixPath
from typing import Any
from xml.etree import ElementTree as ET

from .errors import SystemStructureError
from .fmu import ModelInfo, read_model
from .system import Component, Connection, SystemStructure, validate

try:  # defusedxml is a declared dependency; plain etree with a DTD check otherwise
    from defusedxml import DefusedXmlException
    from defusedxml.ElementTree import fromstring as _safe_fromstring
except ImportError:  # pragma: no cover
    DefusedXmlException = ValueError  # type: ignore[misc,assignment]
    _safe_fromstring = None

__all__ = [
    "DEFAULT_SSD",
    "list_variants",
    "read_ssp",
    "safe_extract",
    "write_ssp",
]

_log = logging.getLogger(__name__)

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "tc": "urn:org.trackcosim:ssp:master:1",
}
for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)

DEFAULT_SSD = "SystemStructure.ssd"
OSP_ANNOTATION = "com.opensimulationplatform"
TC_ANNOTATION = "org.trackcosim.master"
FMU_MIME = "application/x-fmu-sharedlibrary"
CONNECTOR_KINDS = ("input", "output", "parameter", "calculatedParameter")
BASIC_TYPES = ("Real", "Integer", "Boolean", "String")
MAX_RATIO = 100.0
_VARIANT_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


def _q(tag: str) -> str:
    prefix, local = tag.split(":")
    return f"{{{NS[prefix]}}}{local}"


def _fmt_real(x: float) -> str:
    x = float(x)
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "INF" if x > 0 else "-INF"
    return repr(x)


def _parse_real(text: str) -> float:
    return float({"INF": "inf", "-INF": "-inf", "NaN": "nan"}.get(text.strip(), text))


# ---------------------------------------------------------------------------------------
# safe extraction
# ---------------------------------------------------------------------------------------


def _entry_problem(info: zipfile.ZipInfo) -> str | None:
    name = info.filename
    if "\\" in name or name.startswith("/") or re.match(r"^[A-Za-z]:", name):
        return "absolute path or backslash"
    if ".." in PurePosixPath(name).parts:
        return "'..' in the path"
    if stat.S_ISLNK(info.external_attr >> 16):
        return "symbolic link"
    return None


def safe_extract(archive: str | Path, dest: str | Path, max_ratio: float = MAX_RATIO) -> Path:
    """Extract a zip archive, refusing unsafe entries and zip bombs.

    Refused: absolute paths, backslashes, ``..`` components, symbolic links, and a total
    decompressed size above ``max_ratio`` times the archive's size (checked on the
    declared sizes and again on the bytes actually written).

    Raises
    ------
    SystemStructureError
        Naming the archive and the offending entry.
    """
    archive = Path(archive)
    dest = Path(dest).resolve()
    limit = max_ratio * max(archive.stat().st_size, 1)
    where = str(archive)
    try:
        zf = zipfile.ZipFile(archive)
    except zipfile.BadZipFile as exc:
        raise SystemStructureError(f"not a zip archive ({exc}); an .ssp must be a zip file",
                                   source=where) from None
    with zf:
        infos = zf.infolist()
        bad = [f"entry '{i.filename}': {p}" for i in infos if (p := _entry_problem(i))]
        if bad:
            raise SystemStructureError([*bad, "refusing to extract an unsafe archive"],
                                       source=where)
        declared = sum(i.file_size for i in infos)
        if declared > limit:
            raise SystemStructureError(
                f"decompressed size {declared} bytes exceeds {max_ratio:g} x the archive size "
                f"({archive.stat().st_size} bytes); refusing a possible zip bomb", source=where)
        written = 0
        for info in infos:
            target = (dest / info.filename).resolve()
            if dest != target and dest not in target.parents:
                raise SystemStructureError(f"entry '{info.filename}' escapes the target "
                                           "directory", source=where)
            if info.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                with zf.open(info) as src, open(target, "wb") as out:
                    while chunk := src.read(1 << 16):
                        written += len(chunk)
                        if written > limit:
                            raise SystemStructureError(
                                f"entry '{info.filename}' decompresses beyond {max_ratio:g} x "
                                "the archive size; refusing a possible zip bomb", source=where)
                        out.write(chunk)
            except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
                raise SystemStructureError(f"entry '{info.filename}' is corrupt ({exc}); "
                                           "rebuild the archive", source=where) from None
    return dest


# ---------------------------------------------------------------------------------------
# writer
# ---------------------------------------------------------------------------------------


def _connector(parent: ET.Element, var: Any) -> None:
    conn = ET.SubElement(parent, _q("ssd:Connector"), name=var.name, kind=var.causality)
    type_el = ET.SubElement(conn, _q(f"ssc:{var.type}"))
    if var.type == "Real" and var.unit:
        type_el.set("unit", var.unit)


def _parameter_value(var: Any, value: Any) -> tuple[str, dict[str, str]]:
    if var.type == "Real":
        attrs = {"value": _fmt_real(value)}
        if var.unit:
            attrs["unit"] = var.unit
        return "Real", attrs
    if var.type == "Integer":
        return "Integer", {"value": str(int(value))}
    if var.type == "Boolean":
        return "Boolean", {"value": "true" if value else "false"}
    return "String", {"value": str(value)}


def _component(parent: ET.Element, comp: Component, source: str, md: ModelInfo) -> set[str]:
    el = ET.SubElement(parent, _q("ssd:Component"), name=comp.name, type=FMU_MIME,
                       source=source)
    units = set()
    connectors = [v for v in md.variables.values()
                  if v.causality in CONNECTOR_KINDS and v.type in BASIC_TYPES]
    if connectors:
        conns = ET.SubElement(el, _q("ssd:Connectors"))
        for var in connectors:
            _connector(conns, var)
            if var.type == "Real" and var.unit:
                units.add(var.unit)
    if comp.parameters:
        binding = ET.SubElement(ET.SubElement(el, _q("ssd:ParameterBindings")),
                                _q("ssd:ParameterBinding"))
        pset = ET.SubElement(ET.SubElement(binding, _q("ssd:ParameterValues")),
                             _q("ssv:ParameterSet"), version="1.0", name=comp.name)
        params = ET.SubElement(pset, _q("ssv:Parameters"))
        for pname, value in comp.parameters.items():
            var = md.variables[pname]
            p = ET.SubElement(params, _q("ssv:Parameter"), name=pname)
            tag, attrs = _parameter_value(var, value)
            ET.SubElement(p, _q(f"ssv:{tag}"), attrs)
    return units


def _units(root: ET.Element, used: set[str], models: list[ModelInfo]) -> None:
    defs: dict[str, dict[str, float]] = {}
    for md in models:
        for name, base in md.unit_definitions.items():
            defs.setdefault(name, base)
    known = sorted(u for u in used if defs.get(u))
    undefined = sorted(u for u in used if u not in known)
    if undefined:
        _log.info("units without a definition in the FMUs (not listed in ssd:Units): %s",
                  ", ".join(undefined))
    if not known:
        return
    units_el = ET.SubElement(root, _q("ssd:Units"))
    for name in known:
        base = defs[name]
        attrs = {k: str(int(v)) for k, v in base.items() if k not in ("factor", "offset") and v}
        if base.get("factor", 1.0) != 1.0:
            attrs["factor"] = _fmt_real(base["factor"])
        if base.get("offset", 0.0) != 0.0:
            attrs["offset"] = _fmt_real(base["offset"])
        unit = ET.SubElement(units_el, _q("ssc:Unit"), name=name)
        ET.SubElement(unit, _q("ssc:BaseUnit"), attrs)


def _ssd(system: SystemStructure, variant: str, sources: Mapping[str, str],
         models: Mapping[str, ModelInfo]) -> bytes:
    root = ET.Element(_q("ssd:SystemStructureDescription"), version="1.0", name=system.name)
    sys_el = ET.SubElement(root, _q("ssd:System"), name=system.name)
    if system.description:
        sys_el.set("description", system.description)
    elements = ET.SubElement(sys_el, _q("ssd:Elements"))
    used_units: set[str] = set()
    for name, comp in system.components.items():
        used_units |= _component(elements, comp, sources[name], models[name])
    if system.connections:
        conns = ET.SubElement(sys_el, _q("ssd:Connections"))
        for c in system.connections:
            ET.SubElement(conns, _q("ssd:Connection"), startElement=c.src_component,
                          startConnector=c.src_variable, endElement=c.dst_component,
                          endConnector=c.dst_variable)
    _units(root, used_units, list(models.values()))
    exp = ET.SubElement(root, _q("ssd:DefaultExperiment"),
                        startTime=_fmt_real(system.start_time),
                        stopTime=_fmt_real(system.stop_time))
    anns = ET.SubElement(exp, _q("ssd:Annotations"))
    osp = ET.SubElement(anns, _q("ssc:Annotation"), type=OSP_ANNOTATION)
    ET.SubElement(ET.SubElement(osp, _q("osp:Algorithm")), _q("osp:FixedStepAlgorithm"),
                  baseStepSize=_fmt_real(system.step_size))
    tc = ET.SubElement(anns, _q("ssc:Annotation"), type=TC_ANNOTATION)
    master = ET.SubElement(tc, _q("tc:Master"), variant=variant,
                           stepSize=_fmt_real(system.step_size))
    if system.order is not None:
        order = ET.SubElement(master, _q("tc:Order"))
        for name in system.order:
            ET.SubElement(order, _q("tc:Component"), name=name)
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def write_ssp(
    path: str | Path,
    variants: Mapping[str, SystemStructure],
    default: str,
    models: Mapping[str, Mapping[str, ModelInfo]] | None = None,
) -> Path:
    """Write an SSP archive with one SSD per variant.

    Parameters
    ----------
    path : str or Path
        The ``.ssp`` file to write (overwritten).
    variants : mapping of variant name to SystemStructure
        Variant names must be usable as file names (letters, digits, ``_ . -``).
    default : str
        The variant stored as ``SystemStructure.ssd``.
    models : mapping of variant name to {component: ModelInfo}, optional
        Model descriptions; read from the components' sources if omitted.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    SystemStructureError
        Bad variant names, or a variant that does not validate against its FMUs.
    """
    path = Path(path)
    problems = []
    if default not in variants:
        problems.append(f"default variant '{default}' is not one of {sorted(variants)}")
    for name in variants:
        if not _VARIANT_RE.match(name) or name == DEFAULT_SSD[:-4]:
            problems.append(f"variant name {name!r} is not usable as a file name; use "
                            "letters, digits, '_', '.', '-' (and not 'SystemStructure')")
    if problems:
        raise SystemStructureError(problems, source=str(path))
    files: dict[Path, str] = {}  # resolved source -> archive name
    variant_models: dict[str, dict[str, ModelInfo]] = {}
    variant_sources: dict[str, dict[str, str]] = {}
    read_cache: dict[Path, ModelInfo] = {}
    for vname, system in variants.items():
        given = (models or {}).get(vname, {})
        mds, srcs = {}, {}
        for cname, comp in system.components.items():
            src = Path(comp.source).resolve()
            if cname in given:
                mds[cname] = given[cname]
            else:
                if src not in read_cache:
                    read_cache[src] = read_model(src)
                mds[cname] = read_cache[src]
            if src not in files:
                stem, n = src.stem, 1
                arcname = f"resources/{src.name}"
                while arcname in files.values():
                    n += 1
                    arcname = f"resources/{stem}_{n}{src.suffix}"
                files[src] = arcname
            srcs[cname] = files[src]
        validate(system, mds)
        variant_models[vname], variant_sources[vname] = mds, srcs
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        order = [default] + [v for v in variants if v != default]
        for vname in order:
            arc = DEFAULT_SSD if vname == default else f"{vname}.ssd"
            zf.writestr(arc, _ssd(variants[vname], vname, variant_sources[vname],
                                  variant_models[vname]))
        for src, arcname in files.items():
            zf.write(src, arcname, compress_type=zipfile.ZIP_STORED)
    os.replace(tmp, path)
    return path


# ---------------------------------------------------------------------------------------
# reader
# ---------------------------------------------------------------------------------------


def _parse_xml(data: bytes, where: str) -> ET.Element:
    try:
        if _safe_fromstring is not None:
            return _safe_fromstring(data, forbid_dtd=True, forbid_entities=True,
                                    forbid_external=True)
        if b"<!DOCTYPE" in data or b"<!ENTITY" in data:  # pragma: no cover
            raise SystemStructureError("DTDs and entities are not allowed", source=where)
        return ET.fromstring(data)  # pragma: no cover
    except ET.ParseError as exc:
        line, col = exc.position
        raise SystemStructureError(f"line {line}, column {col}: malformed XML ({exc})",
                                   source=where) from None
    except DefusedXmlException as exc:
        raise SystemStructureError(f"forbidden XML construct ({exc}); DTDs and entities are "
                                   "not allowed in SSP files", source=where) from None


def _typed(tag: str, text: str) -> Any:
    if tag == "Real":
        return _parse_real(text)
    if tag in ("Integer", "Enumeration"):
        return int(text)
    if tag == "Boolean":
        if text.strip() not in ("true", "false", "1", "0"):
            raise ValueError(f"{text!r} is not a boolean")
        return text.strip() in ("true", "1")
    return text


def _parameter_set(pset: ET.Element, where: str, problems: list[str]) -> dict[str, Any]:
    values: dict[str, Any] = {}
    for p in pset.iterfind("ssv:Parameters/ssv:Parameter", NS):
        pname = p.get("name", "")
        for tag in ("Real", "Integer", "Boolean", "String", "Enumeration"):
            el = p.find(f"ssv:{tag}", NS)
            if el is not None:
                try:
                    values[pname] = _typed(tag, el.get("value", ""))
                except ValueError as exc:
                    problems.append(f"{where}: parameter '{pname}': {exc}")
                break
        else:
            problems.append(f"{where}: parameter '{pname}' has no Real/Integer/Boolean/String "
                            "value (Binary is not supported)")
    return values


def _bindings(el: ET.Element, cname: str, root: Path, problems: list[str]) -> dict[str, Any]:
    values: dict[str, Any] = {}
    for b in el.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        where = f"component '{cname}'"
        if b.find("ssd:ParameterMapping", NS) is not None:
            problems.append(f"{where}: ssd:ParameterMapping is not supported; "
                            "bind the values directly")
        prefix = b.get("prefix", "")
        sets: list[ET.Element] = []
        source = b.get("source")
        if source is not None:
            ssv = (root / source).resolve()
            if root not in ssv.parents or not ssv.is_file():
                problems.append(f"{where}: parameter file '{source}' is missing from the "
                                "archive")
                continue
            sets.append(_parse_xml(ssv.read_bytes(), str(ssv.name)))
        sets += b.findall("ssd:ParameterValues/ssv:ParameterSet", NS)
        for pset in sets:
            for name, value in _parameter_set(pset, where, problems).items():
                values[name[len(prefix):] if prefix and name.startswith(prefix) else name] = value
    return values


def _annotations(exp: ET.Element | None) -> tuple[float | None, float | None, Any]:
    """(tc step size, osp step size, tc Master element) from DefaultExperiment."""
    if exp is None:
        return None, None, None
    tc_step = osp_step = master = None
    for ann in exp.iterfind("ssd:Annotations/*", NS):  # ssc:Annotation (some tools: ssd:)
        if ann.get("type") == OSP_ANNOTATION:
            fixed = ann.find("osp:Algorithm/osp:FixedStepAlgorithm", NS)
            if fixed is not None and fixed.get("baseStepSize"):
                osp_step = _parse_real(fixed.get("baseStepSize"))
        elif ann.get("type") == TC_ANNOTATION:
            master = ann.find("tc:Master", NS)
            if master is not None and master.get("stepSize"):
                tc_step = _parse_real(master.get("stepSize"))
    return tc_step, osp_step, master


def _read_ssd(ssd_path: Path, root: Path, where: str) -> tuple[SystemStructure, str]:
    doc = _parse_xml(ssd_path.read_bytes(), where)
    if doc.tag != _q("ssd:SystemStructureDescription"):
        raise SystemStructureError(f"root element is {doc.tag}, expected "
                                   "ssd:SystemStructureDescription (SSP 1.0)", source=where)
    problems: list[str] = []
    sys_el = doc.find("ssd:System", NS)
    if sys_el is None:
        raise SystemStructureError("no ssd:System element", source=where)
    name = sys_el.get("name") or doc.get("name") or ssd_path.stem
    components: dict[str, Component] = {}
    for el in sys_el.iterfind("ssd:Elements/*", NS):
        cname = el.get("name", "")
        if el.tag != _q("ssd:Component"):
            problems.append(f"element '{cname}': {el.tag.split('}')[-1]} elements are not "
                            "supported (only flat systems of FMU components)")
            continue
        source = el.get("source", "")
        if cname in components:
            problems.append(f"component '{cname}' is defined twice")
        if "://" in source or source.startswith("/"):
            problems.append(f"component '{cname}': source '{source}' must be a relative path "
                            "inside the archive")
            continue
        fmu = (root / source).resolve()
        if root not in fmu.parents or not fmu.is_file():
            problems.append(f"component '{cname}': referenced FMU '{source}' is missing from "
                            "the archive; add it under resources/")
        params = _bindings(el, cname, root, problems)
        components[cname] = Component(cname, str(fmu), params)
    connections = []
    for c in sys_el.iterfind("ssd:Connections/ssd:Connection", NS):
        conn = Connection(c.get("startElement", ""), c.get("startConnector", ""),
                          c.get("endElement", ""), c.get("endConnector", ""))
        for comp in (conn.src_component, conn.dst_component):
            if comp not in components:
                problems.append(f"connection {conn}: unknown component '{comp}' "
                                f"(components: {', '.join(components) or 'none'})")
        if c.find("ssc:LinearTransformation", NS) is not None or c.find(
                "ssd:LinearTransformation", NS) is not None:
            problems.append(f"connection {conn}: transformations are not supported")
        connections.append(conn)
    exp = doc.find("ssd:DefaultExperiment", NS)
    tc_step, osp_step, master = _annotations(exp)
    step = tc_step if tc_step is not None else osp_step
    settings: dict[str, Any] = {}
    if step is None:
        _log.warning("%s: no step size annotation; using the default %r s", where,
                     SystemStructure.step_size)
    else:
        settings["step_size"] = step
    if exp is not None and exp.get("startTime"):
        settings["start_time"] = _parse_real(exp.get("startTime"))
    if exp is not None and exp.get("stopTime"):
        settings["stop_time"] = _parse_real(exp.get("stopTime"))
    else:
        _log.warning("%s: no stop time in ssd:DefaultExperiment; using the default %r s",
                     where, SystemStructure.stop_time)
    variant = ssd_path.stem
    if master is not None:
        variant = master.get("variant") or variant
        order_el = master.find("tc:Order", NS)
        if order_el is not None:
            settings["order"] = [c.get("name", "") for c in order_el.iterfind("tc:Component", NS)]
    if problems:
        raise SystemStructureError(problems, source=where)
    system = SystemStructure(name=name, components=components, connections=connections,
                             description=sys_el.get("description", ""), **settings)
    return system, variant


def _ssd_names(zf: zipfile.ZipFile) -> list[str]:
    return [n for n in zf.namelist() if "/" not in n and n.endswith(".ssd")]


def list_variants(path: str | Path) -> list[str]:
    """Variant names in an SSP archive, the default (``SystemStructure.ssd``) first.

    The default variant's name is the one stored in its trackcosim annotation, else
    ``'SystemStructure'``; other variants are named after their file.
    """
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            names = _ssd_names(zf)
            data = zf.read(DEFAULT_SSD) if DEFAULT_SSD in names else None
    except (OSError, zipfile.BadZipFile) as exc:
        raise SystemStructureError(f"cannot open ({exc})", source=str(path)) from None
    if data is None:
        raise SystemStructureError(f"no {DEFAULT_SSD} at the archive root", source=str(path))
    doc = _parse_xml(data, f"{path}!{DEFAULT_SSD}")
    _, _, master = _annotations(doc.find("ssd:DefaultExperiment", NS))
    default = (master.get("variant") if master is not None else None) or DEFAULT_SSD[:-4]
    others = sorted(n[:-4] for n in names if n != DEFAULT_SSD)
    return [default, *others]


def read_ssp(
    path: str | Path, variant: str | None = None, extract_dir: str | Path | None = None
) -> SystemStructure:
    """Read one variant of an SSP archive.

    Parameters
    ----------
    path : str or Path
        The ``.ssp`` file.
    variant : str, optional
        Variant name (see :func:`list_variants`); default: ``SystemStructure.ssd``.
    extract_dir : str or Path, optional
        Where to extract the archive (FMU sources point there).  Default: a new
        temporary directory (left in place: the FMUs are used from it).

    Raises
    ------
    SystemStructureError
        Unsafe archive, malformed XML (with line), missing FMUs, unknown components,
        unknown variant -- naming the file.
    """
    path = Path(path)
    if not path.is_file():
        raise SystemStructureError("file not found", source=str(path))
    dest = Path(extract_dir) if extract_dir is not None else Path(
        tempfile.mkdtemp(prefix="trackcosim-ssp-"))
    dest.mkdir(parents=True, exist_ok=True)
    try:
        root = safe_extract(path, dest)  # refuse unsafe archives before anything else
        variants = list_variants(path)
        if variant is None or variant == variants[0] or variant == DEFAULT_SSD[:-4]:
            ssd = DEFAULT_SSD
        elif variant in variants:
            ssd = f"{variant}.ssd"
        else:
            raise SystemStructureError(f"no variant '{variant}'; the archive has "
                                       f"{', '.join(variants)}", source=str(path))
        system, _ = _read_ssd(root / ssd, root, f"{path}!{ssd}")
    except SystemStructureError:
        if extract_dir is None:
            shutil.rmtree(dest, ignore_errors=True)
        raise
    return system
