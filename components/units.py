"""Unit strings of the block declarations as SI base-unit exponents.

Used by the FMU builders to write ``UnitDefinitions`` (``"m/s2"`` -> m: 1, s: -2).  The
grammar is FMI's: ``numerator[/denominator]``, factors joined by ``.``, each a unit symbol
with an optional integer power (``m2``, ``s-1``); ``"1"`` is dimensionless.
"""

from __future__ import annotations

import re

BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
DERIVED: dict[str, dict[str, int]] = {
    **{b: {b: 1} for b in BASE_UNITS},
    "N": {"kg": 1, "m": 1, "s": -2}, "J": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3}, "Pa": {"kg": 1, "m": -1, "s": -2},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1}, "Hz": {"s": -1}, "1": {},
}
_TOKEN = re.compile(r"^([A-Za-z]+|1)(-?\d+)?$")


def base_unit(unit: str) -> dict[str, int] | None:
    """SI exponents of ``unit`` (``"m/s2"``, ``"N.m"``, ``"kg.m2"``, ``"1"``), None if unknown."""
    exponents: dict[str, int] = {}
    for sign, part in zip((1, -1), unit.split("/", 1), strict=False):
        for token in part.split("."):
            match = _TOKEN.match(token)
            if match is None or match.group(1) not in DERIVED:
                return None
            power = sign * int(match.group(2) or 1)
            for base, exp in DERIVED[match.group(1)].items():
                exponents[base] = exponents.get(base, 0) + power * exp
    return {b: e for b, e in exponents.items() if e}
