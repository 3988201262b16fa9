"""``trackcosim build``: the four FMUs and the SSP system description of every case.

Writes into the output folder:

- ``trackcosim_reference.fmu``, ``trackcosim_observer.fmu``, ``trackcosim_controller.fmu``,
  ``trackcosim_plant.fmu`` (pythonfmu, conformant, see ``orchestrator.build``);
- ``trackcosim.ssp``: one SSD variant per case (``SystemStructure.ssd`` is ``abc-ssmo``),
  each with the components, the connections, every parameter value of the case, the
  default experiment and the Gauss-Seidel order;
- ``build-info.json``: the digest of the sources the FMUs were built from, so that a stale
  build is detected and rebuilt by ``trackcosim run``.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

from components.scenario import (
    BLOCKS,
    CASES,
    ORDER,
    STEP_SIZE,
    STOP_TIME,
    T0,
    Case,
    connections,
)

from .build import build_block_fmu
from .ssp import write_ssp
from .system import Component, Connection, SystemStructure

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[1]
SSP_NAME = "trackcosim.ssp"
DEFAULT_VARIANT = "abc-ssmo"
INFO_NAME = "build-info.json"


def fmu_name(block: str) -> str:
    return f"trackcosim_{block}"


def source_digest() -> str:
    """SHA-256 over every source that goes into the FMUs and the SSP."""
    files = sorted((REPO_ROOT / "components").glob("*.py")) + sorted(
        (REPO_ROOT / "fmus").glob("*.py")) + [
        REPO_ROOT / "orchestrator" / n for n in ("build.py", "fmubuild.py", "ssp.py")]
    h = hashlib.sha256()
    for path in files:
        h.update(path.relative_to(REPO_ROOT).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def is_current(out_dir: Path) -> bool:
    """True if ``out_dir`` holds a complete build of the current sources."""
    info = out_dir / INFO_NAME
    if not info.is_file():
        return False
    try:
        data = json.loads(info.read_text())
    except ValueError:
        return False
    wanted = [out_dir / f"{fmu_name(b)}.fmu" for b in BLOCKS] + [out_dir / SSP_NAME]
    return data.get("digest") == source_digest() and all(p.is_file() for p in wanted)


def case_system(case: Case, fmus: dict[str, Path]) -> SystemStructure:
    """The SSP system of one case: every parameter value written explicitly."""
    params = case.block_parameters()
    components = {}
    for name in ORDER:
        values = {**BLOCKS[name].defaults(), **params[name]}
        components[name] = Component(name, str(fmus[name]), values)
    return SystemStructure(
        name=case.name,
        components=components,
        connections=[Connection(c.src, c.src_var, c.dst, c.dst_var)
                     for c in connections(case.slip_source)],
        start_time=T0,
        stop_time=STOP_TIME,
        step_size=STEP_SIZE,
        order=list(ORDER),
        description=case.description,
    )


def build_fmus(out_dir: Path) -> dict[str, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    made = {}
    for block in ORDER:
        script = REPO_ROOT / "fmus" / f"{block}.py"
        log.info("building %s from %s", fmu_name(block), script)
        made[block] = build_block_fmu(script, out_dir, model_name=fmu_name(block))
    return made


def write_system(out_dir: Path, fmus: dict[str, Path]) -> Path:
    variants = {name: case_system(case, fmus) for name, case in CASES.items()}
    return write_ssp(out_dir / SSP_NAME, variants, default=DEFAULT_VARIANT)


def build_all(out_dir: Path) -> list[Path]:
    """Build the FMUs and the SSP into ``out_dir``; return the files written."""
    out_dir = Path(out_dir)
    fmus = build_fmus(out_dir)
    ssp = write_system(out_dir, fmus)
    (out_dir / INFO_NAME).write_text(json.dumps({"digest": source_digest()}, indent=2) + "\n")
    return [*fmus.values(), ssp]


def ensure_built(out_dir: Path) -> Path:
    """Build into ``out_dir`` unless it already holds the current build; return the SSP."""
    out_dir = Path(out_dir)
    if not is_current(out_dir):
        log.warning("building the FMUs into %s (missing or older than the sources)", out_dir)
        build_all(out_dir)
    return out_dir / SSP_NAME
