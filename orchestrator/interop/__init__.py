"""Our FMUs in other FMI tools: libcosim, Ecos, container FMUs, OSP system structures.

- :mod:`.common`: :class:`InteropResult`, loading a case from an SSP, comparisons, our
  own master as a runner (:func:`run_master`), the environment a non-Python host needs;
- :mod:`.libcosim`, :mod:`.ecos`: ``run_case(ssp, case, *, stop_time=None,
  step_size=None, signals=None) -> InteropResult`` in libcosim / Ecos;
- :mod:`.replay`: our master on another tool's time grid;
- :mod:`.osp`: ``OspSystemStructure.xml`` per case;
- :mod:`.container`: the closed loop as one container FMU (fmu-manipulation-toolbox).

The tool packages (libcosimpy, ecospy, fmu-manipulation-toolbox: the ``interop`` extra)
are imported when a runner is called, not when this package is imported.
"""

from .common import (
    InteropError,
    InteropResult,
    load_case,
    max_abs_difference,
    python_host_env,
    run_master,
)

__all__ = [
    "InteropError",
    "InteropResult",
    "load_case",
    "max_abs_difference",
    "python_host_env",
    "run_master",
]
