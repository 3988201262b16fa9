"""Test-only blocks for fault injection, bundled into FMUs by the tests (issue 6).

``FaultyPlant`` is the plant with two extra parameters: at the first step with
t >= ``fault_time`` it does ``fault_kind``: "warning" or "error" (logged through the
standard ``logging`` module, which the FMU base turns into fmi2Warning / fmi2Error),
"fatal" (an exception), "nan" (a non-finite output), "crash" (a segmentation fault), or
"discard" (handled by the slave script: fmi2DoStep returns fmi2Discard).
"""

import ctypes
import logging

from components.block import Var
from components.plant import Plant

log = logging.getLogger(__name__)
KINDS = ("none", "warning", "error", "fatal", "nan", "crash", "discard")


class FaultyPlant(Plant):
    PARAMETERS = (
        *Plant.PARAMETERS,
        Var("fault_time", "s", "Time of the injected fault", 1.0),
        Var("fault_kind", "", "Injected fault", "none", kind="string", choices=KINDS),
    )

    def step(self, t, h, inputs):
        kind, due = self.params["fault_kind"], t >= self.params["fault_time"] - 1e-9
        if due and kind == "warning":
            log.warning("injected warning at t=%r: wheel slip sensor saturated", t)
        elif due and kind == "error":
            log.error("injected error at t=%r: drive controller fault", t)
            return
        elif due and kind == "fatal":
            raise RuntimeError(f"injected exception at t={t!r}")
        elif due and kind == "crash":
            ctypes.string_at(0)  # segmentation fault
        super().step(t, h, inputs)
        if due and kind == "nan":
            self.outputs["X"] = float("nan")
