"""Track slip profiles: (iL(t), iR(t), phi(t)) as smooth functions of time.

- ``none``: no slip.
- ``constant``: fixed iL, iR, phi.
- ``paper``: a smooth profile that looks like the paper's Figure 6 (not given numerically
  there; see ``../shared/design/paper-notes.md``), larger on the turn (10-20 s):
  turn(t) = (tanh((t-10)/0.6) - tanh((t-20)/0.6))/2,
  iL = 0.08 + 0.02 sin(2 pi t/6) + 0.10 turn(t),
  iR = 0.06 + 0.02 sin(2 pi t/8 + 1) + 0.04 turn(t),
  phi = 2 deg + 0.8 deg sin(2 pi t/10) + 3 deg turn(t).
  Every number is scaled by ``scale`` (1 = as above).
- ``random``: seeded random smooth profiles for Monte Carlo: a mean drawn uniformly, plus
  a sum of ``n_modes`` sinusoids with random periods (4-20 s) and phases, plus a random
  turn bump; the result is clipped to the accepted ranges.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

SLIP_MAX = 0.95  # slip ratios are accepted in [0, 1); the plant clips profiles to this
PHI_MAX = math.radians(30.0)

PROFILES = ("none", "constant", "paper", "random")


def turn_window(t: float, t_on: float = 10.0, t_off: float = 20.0, width: float = 0.6) -> float:
    """Smooth indicator of the turn: ~1 on [t_on, t_off], ~0 elsewhere."""
    return 0.5 * (math.tanh((t - t_on) / width) - math.tanh((t - t_off) / width))


@dataclass(frozen=True)
class SlipSample:
    iL: float
    iR: float
    phi: float


class SlipProfile:
    """Base: ``profile(t) -> SlipSample``."""

    def __call__(self, t: float) -> SlipSample:
        raise NotImplementedError


class NoSlip(SlipProfile):
    def __call__(self, t: float) -> SlipSample:
        return SlipSample(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ConstantSlip(SlipProfile):
    iL: float
    iR: float
    phi: float

    def __call__(self, t: float) -> SlipSample:
        return SlipSample(self.iL, self.iR, self.phi)


@dataclass(frozen=True)
class PaperSlip(SlipProfile):
    """The paper-like default profile (Figure 6 look-alike), scaled by ``scale``."""

    scale: float = 1.0

    def __call__(self, t: float) -> SlipSample:
        turn = turn_window(t)
        s = self.scale
        iL = s * (0.08 + 0.02 * math.sin(2 * math.pi * t / 6) + 0.10 * turn)
        iR = s * (0.06 + 0.02 * math.sin(2 * math.pi * t / 8 + 1) + 0.04 * turn)
        phi = s * math.radians(2.0 + 0.8 * math.sin(2 * math.pi * t / 10) + 3.0 * turn)
        return SlipSample(iL, iR, phi)


class RandomSlip(SlipProfile):
    """Seeded random smooth profile; the same seed gives the same profile everywhere."""

    def __init__(self, seed: int, scale: float = 1.0, n_modes: int = 3) -> None:
        rng = random.Random(int(seed))
        self.channels = []
        for mean_hi, amp_hi, bump_hi in ((0.15, 0.03, 0.12), (0.15, 0.03, 0.12), (4.0, 1.0, 4.0)):
            mean = rng.uniform(0.0, mean_hi)
            modes = [
                (rng.uniform(0.0, amp_hi), 2 * math.pi / rng.uniform(4.0, 20.0),
                 rng.uniform(0, 2 * math.pi))
                for _ in range(n_modes)
            ]
            bump = rng.uniform(0.0, bump_hi)
            self.channels.append((mean, modes, bump))
        self.scale = scale

    def _channel(self, index: int, t: float) -> float:
        mean, modes, bump = self.channels[index]
        value = mean + bump * turn_window(t)
        for amp, w, phase in modes:
            value += amp * math.sin(w * t + phase)
        return self.scale * value

    def __call__(self, t: float) -> SlipSample:
        iL = min(max(self._channel(0, t), 0.0), SLIP_MAX)
        iR = min(max(self._channel(1, t), 0.0), SLIP_MAX)
        phi = min(max(math.radians(self._channel(2, t)), -PHI_MAX), PHI_MAX)
        return SlipSample(iL, iR, phi)


def make_profile(
    kind: str,
    *,
    iL: float = 0.0,
    iR: float = 0.0,
    phi: float = 0.0,
    seed: int = 0,
    scale: float = 1.0,
) -> SlipProfile:
    """Build a profile by name (one of ``PROFILES``)."""
    if kind == "none":
        return NoSlip()
    if kind == "constant":
        return ConstantSlip(iL, iR, phi)
    if kind == "paper":
        return PaperSlip(scale)
    if kind == "random":
        return RandomSlip(seed, scale)
    raise ValueError(f"unknown slip profile {kind!r}; choose one of {', '.join(PROFILES)}")
