"""The ``neum_gpr`` learner: ẋ = f̂(x) + u(x), a GP nominal DS made stable by a NEUM energy.

* f̂: exact GP regression of the (subsampled) demo velocities, see :mod:`dsbench_neum_gpr.gp`;
* V: the neural energy function with a unique minimum, see :mod:`dsbench_neum_gpr.neum`;
* u: the minimum-norm correction with ∇Vᵀ(f̂ + u) ≤ −ρ(x), ρ(x) = γ‖∇V(x)‖, in closed form for
  the single constraint: u = −max(0, ∇Vᵀf̂ + ρ) ∇V / ‖∇V‖².

So V̇ ≤ −γ‖∇V‖ < 0 away from the goal: wherever the GP's velocity does not already descend V at
rate γ along −∇V/‖∇V‖, the correction supplies that speed. γ is a speed (``gamma`` times the
fastest demo speed), which keeps the flow moving near the goal and far from the demos, where the
zero-mean GP's velocity fades to 0.
"""

from __future__ import annotations

import numpy as np

from dsbench.learner import Learner

from dsbench_neum_gpr.gp import PosteriorMean, fit_hyperparameters, solve
from dsbench_neum_gpr.neum import Energy, fit_energy


class NeumGPR(Learner):
    name = "neum_gpr"
    certified = True
    param_docs = {  # symbols: dsbench_neum_gpr.neum and .gp
        "max_points": "demo points the GP and the energy are fitted on (evenly subsampled)",
        "gp_iters": "optimiser steps of the GP's marginal likelihood",
        "hidden": "tanh units of the energy function V",
        "beta": "β, sharpness of the tanh(β cos∠(∇V, ẋ)) loss",
        "l2": "λ, L2 weight on the energy's parameters",
        "eps": "ε of V's features ‖x‖^{1+ε}, ‖x‖^ε x",
        "alpha": "α of V's quadratic term α‖x / S‖² (keeps V radially unbounded; > 0)",
        "delta": "δ in (0, 1] of the constraints that make the minimum unique",
        "neum_iters": "L-BFGS iterations per start of the energy fit",
        "restarts": "starts of the energy fit (the best loss wins)",
        "gamma": "γ, the decrease rate of V as a fraction of the fastest demo speed (> 0)",
        "seed": "seeds the energy fit's starts",
    }

    def __init__(
        self,
        *,
        max_points: int = 1000,
        gp_iters: int = 50,
        hidden: int = 10,
        beta: float = 10.0,
        l2: float = 1e-6,
        eps: float = 1e-10,
        alpha: float = 1e-3,
        delta: float = 1e-6,
        neum_iters: int = 500,
        restarts: int = 3,
        gamma: float = 0.2,
        seed: int = 0,
    ):
        self.max_points = max_points
        self.gp_iters = gp_iters
        self.hidden = hidden
        self.beta = beta
        self.l2 = l2
        self.eps = eps
        self.alpha = alpha
        self.delta = delta
        self.neum_iters = neum_iters
        self.restarts = restarts
        self.gamma = gamma
        self.seed = seed

    # -- training ---------------------------------------------------------------------------
    def fit(self, demos) -> "NeumGPR":
        if not 0 < self.delta <= 1:
            raise ValueError(f"delta must lie in (0, 1], got {self.delta}")
        # both keep the certificate strict: α > 0 keeps ∇V ≠ 0 where every tanh saturates
        if not (self.alpha > 0 and self.gamma > 0):
            raise ValueError(f"alpha and gamma must be positive, got alpha={self.alpha}, gamma={self.gamma}")
        if self.max_points < len(demos) * 2 + 1:
            raise ValueError(f"max_points={self.max_points} leaves fewer than 2 points per demo for {len(demos)} demos")
        x, xd = _subsample(demos, self.max_points - 1)
        d = x.shape[1]
        radius = float(np.max(np.linalg.norm(np.concatenate([dm.x for dm in demos]), axis=1)))
        speeds = np.linalg.norm(np.concatenate([dm.xd for dm in demos]), axis=1)
        vscale = float(np.sqrt(np.mean(speeds ** 2)))

        gx = np.vstack([x, np.zeros((1, d))]) / radius  # the goal: a noise-free zero-velocity point
        gy = np.vstack([xd, np.zeros((1, d))]) / vscale
        noisy = np.r_[np.ones(len(x)), 0.0]
        hyper = fit_hyperparameters(gx, gy, noisy, iters=self.gp_iters, lengthscale=0.2)
        alpha_gp = solve(gx, gy, noisy, hyper)

        # s as in the authors' code: z is O(1) at half the demos' radius; S does the same for α‖x‖²
        half = radius / 2
        energy = fit_energy(x, xd, hidden=self.hidden, beta=self.beta, l2=self.l2, eps=self.eps, alpha=self.alpha,
                            delta=self.delta, s=half ** (1 + self.eps), S=half, iters=self.neum_iters,
                            restarts=self.restarts, seed=self.seed)

        self.X_ = gx
        self.gp_alpha_ = alpha_gp
        self.lengthscale_ = hyper["lengthscale"]
        self.outputscale_ = hyper["outputscale"]
        self.noise_ = hyper["noise"]
        self.A_, self.b_, self.w_ = energy["A"], energy["b"], energy["w"]
        self.energy_loss_ = float(energy["loss"])
        self.radius_ = radius
        self.vscale_ = vscale
        self.rho_speed_ = self.gamma * float(speeds.max())
        self._prepare()
        self.dim_ = d
        return self

    def _prepare(self) -> None:
        """Query-time structures from the learned state only, so fit and load predict identically."""
        self._mean = PosteriorMean(self.X_, self.gp_alpha_, self.lengthscale_, self.outputscale_)
        half = self.radius_ / 2
        self._energy = Energy(self.A_, self.b_, self.w_, eps=self.eps, alpha=self.alpha,
                              s=half ** (1 + self.eps), S=half)
        self._out_scale = self.vscale_
        self._in_scale = 1.0 / self.radius_

    # -- the DS -----------------------------------------------------------------------------
    def nominal(self, x) -> np.ndarray:
        """The GP's posterior mean velocity f̂(x), (n, d)."""
        x = self.check_input(x)
        return self._mean(x * self._in_scale) * self._out_scale

    def correction(self, x) -> np.ndarray:
        """The minimum-norm u(x) that makes f̂ + u descend V at rate ρ(x) = γ‖∇V‖, (n, d)."""
        x = self.check_input(x)
        return self._correction(x, self._mean(x * self._in_scale) * self._out_scale)

    def _correction(self, x: np.ndarray, fhat: np.ndarray) -> np.ndarray:
        gv = self._energy.gradient(x)
        n2 = np.einsum("ij,ij->i", gv, gv)
        excess = np.einsum("ij,ij->i", gv, fhat) + self.rho_speed_ * np.sqrt(n2)
        scale = np.divide(excess, n2, out=np.zeros_like(n2), where=(excess > 0) & (n2 > 0))
        return -scale[:, None] * gv

    def predict(self, x) -> np.ndarray:
        x = self.check_input(x)
        fhat = self._mean(x * self._in_scale) * self._out_scale
        out = fhat + self._correction(x, fhat)
        out[~np.any(x != 0, axis=1)] = 0.0  # the goal is an equilibrium exactly
        return out

    def lyapunov(self, x) -> np.ndarray:
        x = self.check_input(x)
        return self._energy.value(x)

    def lyapunov_gradient(self, x) -> np.ndarray:
        """∇V(x), (n, d)."""
        x = self.check_input(x)
        return self._energy.gradient(x)

    # -- model files ------------------------------------------------------------------------
    def state_dict(self):
        return {
            "X": self.X_, "gp_alpha": self.gp_alpha_, "lengthscale": self.lengthscale_,
            "outputscale": self.outputscale_, "noise": self.noise_,
            "A": self.A_, "b": self.b_, "w": self.w_,
            "scales": np.array([self.radius_, self.vscale_, self.rho_speed_, self.energy_loss_]),
        }

    def load_state_dict(self, state):
        self.X_ = np.asarray(state["X"], dtype=float)
        self.gp_alpha_ = np.asarray(state["gp_alpha"], dtype=float)
        self.lengthscale_ = np.asarray(state["lengthscale"], dtype=float)
        self.outputscale_ = np.asarray(state["outputscale"], dtype=float)
        self.noise_ = np.asarray(state["noise"], dtype=float)
        self.A_ = np.asarray(state["A"], dtype=float)
        self.b_ = np.asarray(state["b"], dtype=float)
        self.w_ = np.asarray(state["w"], dtype=float)
        self.radius_, self.vscale_, self.rho_speed_, self.energy_loss_ = (float(v) for v in state["scales"])
        self._prepare()


def _subsample(demos, budget: int) -> tuple[np.ndarray, np.ndarray]:
    """Evenly spaced samples of every demo, first and last included, ``budget`` points at most in all."""
    per_demo = budget // len(demos)
    xs, xds = [], []
    for dm in demos:
        idx = np.unique(np.linspace(0, len(dm) - 1, min(per_demo, len(dm))).round().astype(int))
        xs.append(dm.x[idx])
        xds.append(dm.xd[idx])
    return np.concatenate(xs), np.concatenate(xds)
