"""3-5-3 back-propagation network that tunes the backstepping gains online (Eqs. 10-24).

Corrections to the paper (``../shared/design/paper-notes.md``):

- The sums of Eqs. (11) and (14) start at index 0: a bias input fixed at 1.
- f = tanh, so f' = 1 - f^2 (the paper's (1 - f^2)/2 is wrong).
- g = (1 + tanh x)/2 lies in (0, 1) and cannot give k2 = 50: the gains are
  k_l = 2 k_l0 g(net_l).  All biases start at 0, so at zero error net_l = 0, g = 1/2 and
  the initial gains are exactly (k10, k20, k30) = (5, 50, 10); g' = 2 g (1 - g).
- Eqs. (19)-(21) use y(k+1), which is in the future.  The gradient of E(k) is taken
  through the forward pass that produced the gains applied over the last step (k-1), with
  a causal Jacobian de_p/dO_l:
  ``sign``: sgn[(e_p(k) - e_p(k-1)) / (O_l(k-1) - O_l(k-2))], 0 when either change is 0
  (the paper's approximation made causal), or
  ``analytic``: h * d(e_p')/d(k_l) * dk_l/dO_l from the error dynamics Eq. (5) under the
  control law Eq. (8) at step k-1.
- Eq. (24)'s double sum is an index slip: delta_j = f'(net_j) sum_l delta_l w_lj.
- The cost of Eq. (17) weights heading error like position error; under slip-rotation
  zero position error needs theta_e = phi, so the heading term is weighted by ``w_theta``.
- The adapted gains are floored at ``k_min_frac * k_l0`` (the Lyapunov argument of Eq. 9
  needs gains bounded away from zero).
"""

from __future__ import annotations

import math
import random
from typing import Any

N_IN, N_HIDDEN, N_OUT = 3, 5, 3
JACOBIANS = ("sign", "analytic")


def _sign(x: float) -> float:
    return 1.0 if x > 0 else -1.0 if x < 0 else 0.0


def error_sensitivity(e: tuple[float, float, float], v_r: float, h: float) -> list[list[float]]:
    """J[p][l] = h * d(e_p')/d(k_l) of Eq. (5) under Eq. (8), at errors e and speed v_r."""
    x_e, y_e, th_e = e
    s = math.sin(th_e)
    return [
        [-h * x_e, h * v_r * y_e * y_e, h * v_r * y_e * s],
        [0.0, -h * v_r * x_e * y_e, -h * v_r * x_e * s],
        [0.0, -h * v_r * y_e, -h * v_r * s],
    ]


class BPNN:
    """The gain-tuning network.  ``gains(e, v_r, h)`` learns from e and returns (k1, k2, k3).

    Parameters
    ----------
    k0 : initial gains (k10, k20, k30), output scale (gains lie in (0, 2 k0)).
    eta, alpha : learning rate and momentum (inertia) of Eqs. (18), (22), (23).
    seed, weight_scale : initial weights uniform in [-scale, scale] from ``seed``.
    w_theta : weight of the heading error in the cost (Eq. 17 with weights 1, 1, w_theta).
    k_min_frac : gain floor as a fraction of k0.
    jacobian : "sign" or "analytic" (see the module docstring).
    """

    def __init__(
        self,
        k0: tuple[float, float, float] = (5.0, 50.0, 10.0),
        *,
        eta: float = 0.2,
        alpha: float = 0.05,
        seed: int = 0,
        weight_scale: float = 0.5,
        w_theta: float = 0.1,
        k_min_frac: float = 0.1,
        jacobian: str = "sign",
    ) -> None:
        if jacobian not in JACOBIANS:
            raise ValueError(f"jacobian must be one of {JACOBIANS}, got {jacobian!r}")
        self.k0 = tuple(float(k) for k in k0)
        self.eta, self.alpha = eta, alpha
        self.w = (1.0, 1.0, w_theta)
        self.k_min = tuple(k_min_frac * k for k in self.k0)
        self.jacobian = jacobian
        rng = random.Random(seed)
        u = rng.uniform
        # Column 0 of each weight row is the bias (input fixed at 1), initialised to 0.
        self.W2 = [[0.0] + [u(-weight_scale, weight_scale) for _ in range(N_IN)]
                   for _ in range(N_HIDDEN)]
        self.W3 = [[0.0] + [u(-weight_scale, weight_scale) for _ in range(N_HIDDEN)]
                   for _ in range(N_OUT)]
        self.dW2 = [[0.0] * (N_IN + 1) for _ in range(N_HIDDEN)]
        self.dW3 = [[0.0] * (N_HIDDEN + 1) for _ in range(N_OUT)]
        self.last: dict[str, Any] | None = None  # forward pass at k-1 and its context
        self.prev_O: list[float] | None = None  # O(k-2)

    # -- network --------------------------------------------------------------------
    def forward(self, e: tuple[float, float, float]) -> dict[str, Any]:
        """Eqs. (10)-(16) with bias inputs; returns all activations."""
        O1 = [1.0, *e]  # Eq. (10), index 0 = bias
        O2 = [1.0]
        for row in self.W2:
            O2.append(math.tanh(sum(w * o for w, o in zip(row, O1, strict=True))))  # (11)-(13)
        net3 = [sum(w * o for w, o in zip(row, O2, strict=True)) for row in self.W3]  # (14)
        O3 = [0.5 * (1.0 + math.tanh(n)) for n in net3]  # Eqs. (15)-(16)
        return {"O1": O1, "O2": O2, "O3": O3}

    def scaled_gains(self, O3: list[float]) -> tuple[float, float, float]:
        """k_l = max(2 k_l0 g_l, k_min_l) (output scaling and gain floor)."""
        return tuple(max(2.0 * k * g, kmin) for k, g, kmin in
                     zip(self.k0, O3, self.k_min, strict=True))

    def output_gradient(self, e: tuple[float, float, float]) -> list[float] | None:
        """dE(k)/dO_l(k-1) with the causal Jacobian; None when it is not yet defined."""
        last = self.last
        if last is None:
            return None
        dEde = [w * x for w, x in zip(self.w, e, strict=True)]
        if self.jacobian == "analytic":
            J = error_sensitivity(last["e"], last["v_r"], last["h"])
            return [sum(dEde[p] * J[p][l] * 2.0 * self.k0[l] for p in range(3))
                    for l in range(N_OUT)]
        if self.prev_O is None:
            return None
        de = [a - b for a, b in zip(e, last["e"], strict=True)]
        dO = [a - b for a, b in zip(last["O3"], self.prev_O, strict=True)]
        return [
            sum(dEde[p] * (_sign(de[p]) * _sign(dO[l])) for p in range(3))
            for l in range(N_OUT)
        ]

    def gradients(self, fwd: dict[str, Any], dEdO: list[float]):
        """Back-propagate dE/dO3 through the forward pass ``fwd``: (dE/dW2, dE/dW3)."""
        O1, O2, O3 = fwd["O1"], fwd["O2"], fwd["O3"]
        # delta_l = -dE/dnet_l with g'(net) = 2 g (1 - g)  (Eqs. 20-21 corrected)
        d3 = [-dEdO[l] * 2.0 * O3[l] * (1.0 - O3[l]) for l in range(N_OUT)]
        # Eq. (24) corrected: delta_j = f'(net_j) sum_l delta_l w_lj with f' = 1 - f^2
        d2 = [(1.0 - O2[j + 1] ** 2) * sum(d3[l] * self.W3[l][j + 1] for l in range(N_OUT))
              for j in range(N_HIDDEN)]
        gW3 = [[-d3[l] * O2[j] for j in range(N_HIDDEN + 1)] for l in range(N_OUT)]
        gW2 = [[-d2[j] * O1[i] for i in range(N_IN + 1)] for j in range(N_HIDDEN)]
        return gW2, gW3

    def learn(self, dEdO: list[float]) -> None:
        """One gradient step with momentum through the stored forward pass (Eqs. 18, 22, 23)."""
        gW2, gW3 = self.gradients(self.last, dEdO)
        eta, alpha = self.eta, self.alpha
        for W, dW, G in ((self.W3, self.dW3, gW3), (self.W2, self.dW2, gW2)):
            for row, drow, grow in zip(W, dW, G, strict=True):
                for i, g in enumerate(grow):
                    drow[i] = -eta * g + alpha * drow[i]
                    row[i] += drow[i]

    def gains(self, e: tuple[float, float, float], v_r: float, h: float) -> tuple[float, ...]:
        """Learn from the error e(k), then return the gains to apply over [k, k+1)."""
        grad = self.output_gradient(e)
        if grad is not None and all(math.isfinite(g) for g in grad):
            self.learn(grad)
        out = self.forward(e)
        if self.last is not None:
            self.prev_O = list(self.last["O3"])
        self.last = {**out, "e": tuple(e), "v_r": v_r, "h": h}
        return self.scaled_gains(out["O3"])

    # -- state --------------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        last = None
        if self.last is not None:
            last = {k: (list(v) if isinstance(v, (list, tuple)) else v)
                    for k, v in self.last.items()}
        return {
            "W2": [list(r) for r in self.W2], "W3": [list(r) for r in self.W3],
            "dW2": [list(r) for r in self.dW2], "dW3": [list(r) for r in self.dW3],
            "last": last, "prev_O": None if self.prev_O is None else list(self.prev_O),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        self.W2 = [list(r) for r in state["W2"]]
        self.W3 = [list(r) for r in state["W3"]]
        self.dW2 = [list(r) for r in state["dW2"]]
        self.dW3 = [list(r) for r in state["dW3"]]
        last = state["last"]
        if last is not None:
            last = dict(last)
            last["e"] = tuple(last["e"])
        self.last = last
        self.prev_O = None if state["prev_O"] is None else list(state["prev_O"])
