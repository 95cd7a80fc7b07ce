"""The ``neum_gpr`` learner: ẋ = f̂(x) + u(x), a GP nominal DS made stable by a NEUM energy.

* f̂: GP regression of the (subsampled) demo velocities, its hyperparameters from the exact
  marginal likelihood, its posterior mean evaluated on a greedy subset of the training inputs
  (subset of regressors, within ``gp_tol`` of the exact mean), see :mod:`dsbench_neum_gpr.gp`;
* V: the neural energy function with a unique minimum, see :mod:`dsbench_neum_gpr.neum`;
* u: the minimum-norm correction with ∇Vᵀ(f̂ + u) ≤ −ρ(x), ρ(x) = γ‖∇V(x)‖, in closed form for
  the single constraint: u = −max(0, ∇Vᵀf̂ + ρ) ∇V / ‖∇V‖².

So V̇ ≤ −γ‖∇V‖ < 0 away from the goal: wherever the GP's velocity does not already descend V at
rate γ along −∇V/‖∇V‖, the correction supplies that speed. γ is a speed (``gamma`` times the
fastest demo speed), which keeps the flow moving near the goal and far from the demos, where the
zero-mean GP's velocity fades to 0. The certificate does not depend on f̂: any nominal field,
exact or sparse, is corrected to it.

A single state (the control loop's call) goes through one numba kernel
(:mod:`dsbench_neum_gpr.kernel`) on tables packed at fit and at load.
"""

from __future__ import annotations

import numpy as np

from dsbench.learner import Learner

from dsbench_neum_gpr.gp import PosteriorMean, fit_hyperparameters, solve, sparse_mean
from dsbench_neum_gpr.kernel import pack_scalars, predict_one
from dsbench_neum_gpr.neum import Energy, fit_energy


#: states of the random-start box on which the sparse GP mean must match the exact one (with the training inputs)
N_CHECK_BOX = 1000


class NeumGPR(Learner):
    name = "neum_gpr"
    certified = True
    param_docs = {  # symbols: dsbench_neum_gpr.neum and .gp
        "max_points": "demo points the GP and the energy are fitted on (evenly subsampled)",
        "gp_iters": "optimiser steps of the GP's marginal likelihood",
        "gp_fit_points": "training points per state dimension whose marginal likelihood sets the hyperparameters (evenly spaced; 0: all)",
        "gp_tol": "largest deviation of the sparse GP mean from the exact one (training inputs and "
                  "the random-start box), per RMS demo speed (0: the exact GP on every point)",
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
        gp_fit_points: int = 250,
        gp_tol: float = 1e-3,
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
        self.gp_fit_points = gp_fit_points
        self.gp_tol = gp_tol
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
        if not self.gp_tol >= 0:
            raise ValueError(f"gp_tol must be >= 0 (0: the exact GP), got {self.gp_tol}")
        if int(self.gp_fit_points) < 0:
            raise ValueError(f"gp_fit_points must be >= 0 (0: all training points), got {self.gp_fit_points}")
        if self.max_points < len(demos) * 2 + 1:
            raise ValueError(f"max_points={self.max_points} leaves fewer than 2 points per demo for {len(demos)} demos")
        x, xd = _subsample(demos, self.max_points - 1)
        d = x.shape[1]
        radius = float(np.max(np.linalg.norm(np.concatenate([dm.x for dm in demos]), axis=1)))
        speeds = np.linalg.norm(np.concatenate([dm.xd for dm in demos]), axis=1)
        vscale = float(np.sqrt(np.mean(speeds ** 2)))

        gx, gy, noisy = gp_training_set(demos, self.max_points, radius, vscale)
        # per state dimension: each output has d lengthscales to pin down, and with 500 points on the 6-D UR5e
        # pose sets (0.3.0) the optimum ran off to lengthscales up to 30 and outputscales up to 294, a field
        # that swept the arm into singularities and the satellite; 2-D LASA keeps 0.3.0's 500 exactly
        fx, fy, fnoisy = _thinned(gx, gy, noisy, int(self.gp_fit_points) * d)
        hyper = fit_hyperparameters(fx, fy, fnoisy, iters=self.gp_iters, lengthscale=0.2)
        alpha_gp = solve(gx, gy, noisy, hyper)
        if self.gp_tol > 0:  # the same posterior mean on far fewer kernel points (gp.sparse_mean)
            check = np.vstack([gx, _box(demos, N_CHECK_BOX) / radius])
            exact = PosteriorMean(gx, alpha_gp, hyper["lengthscale"], hyper["outputscale"])(check)
            blocks = sparse_mean(gx, gy, noisy, hyper, check, exact, tol=self.gp_tol)
            points = np.concatenate([gx[z] for z, _ in blocks])
            weights = np.concatenate([w for _, w in blocks])
            sizes = np.array([len(z) for z, _ in blocks])
        else:
            points, weights, sizes = np.tile(gx, (d, 1)), alpha_gp.ravel(), np.full(d, len(gx))

        # s as in the authors' code: z is O(1) at half the demos' radius; S does the same for α‖x‖²
        half = radius / 2
        energy = fit_energy(x, xd, hidden=self.hidden, beta=self.beta, l2=self.l2, eps=self.eps, alpha=self.alpha,
                            delta=self.delta, s=half ** (1 + self.eps), S=half, iters=self.neum_iters,
                            restarts=self.restarts, seed=self.seed)

        self.X_ = points  # the kernel points of output j: block j of gp_sizes_
        self.gp_alpha_ = weights
        self.gp_sizes_ = sizes
        self.n_train_ = len(gx)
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
        self._mean = mean = PosteriorMean(self.X_, self.gp_alpha_, self.lengthscale_, self.outputscale_,
                                          self.gp_sizes_)
        half = self.radius_ / 2
        self._energy = en = Energy(self.A_, self.b_, self.w_, eps=self.eps, alpha=self.alpha,
                                   s=half ** (1 + self.eps), S=half)
        self._out_scale = self.vscale_
        self._in_scale = 1.0 / self.radius_
        # the single-state kernel's tables (dsbench_neum_gpr.kernel)
        self._G = np.ascontiguousarray(np.vstack([mean.points.T, mean.alpha]))
        self._E = np.ascontiguousarray(np.column_stack([en.A0, en.Ax, self.b_, self.w_]))
        self._c = pack_scalars(self._in_scale, self._out_scale, self.rho_speed_, self.eps, en.quad,
                               self.gp_sizes_, mean.outputscale, mean.inv_l)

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
        if len(x) == 1:  # the control loop's call: one compiled kernel on the tables of _prepare
            return predict_one(x, self._G, self._E, self._c)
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
            "X": self.X_, "gp_alpha": self.gp_alpha_, "gp_sizes": self.gp_sizes_, "n_train": np.array(self.n_train_),
            "lengthscale": self.lengthscale_,
            "outputscale": self.outputscale_, "noise": self.noise_,
            "A": self.A_, "b": self.b_, "w": self.w_,
            "scales": np.array([self.radius_, self.vscale_, self.rho_speed_, self.energy_loss_]),
        }

    def load_state_dict(self, state):
        self.X_ = np.asarray(state["X"], dtype=float)
        self.gp_alpha_ = np.asarray(state["gp_alpha"], dtype=float)
        if self.gp_alpha_.ndim == 2:  # a 0.1 model file: the exact GP, every output on the same points
            D, n = self.gp_alpha_.shape
            self.X_, self.gp_alpha_ = np.tile(self.X_, (D, 1)), self.gp_alpha_.ravel()
            state = {**state, "gp_sizes": np.full(D, n), "n_train": np.array(n)}
        self.gp_sizes_ = np.asarray(state["gp_sizes"], dtype=int)
        self.n_train_ = int(state["n_train"])
        self.lengthscale_ = np.asarray(state["lengthscale"], dtype=float)
        self.outputscale_ = np.asarray(state["outputscale"], dtype=float)
        self.noise_ = np.asarray(state["noise"], dtype=float)
        self.A_ = np.asarray(state["A"], dtype=float)
        self.b_ = np.asarray(state["b"], dtype=float)
        self.w_ = np.asarray(state["w"], dtype=float)
        self.radius_, self.vscale_, self.rho_speed_, self.energy_loss_ = (float(v) for v in state["scales"])
        self._prepare()


def gp_training_set(demos, max_points: int, radius: float, vscale: float):
    """The GP's normalised training set: inputs (n, d) / radius, outputs / vscale, and which are noisy.

    The demos subsampled to max_points − 1 states, then the goal as a noise-free zero-velocity point."""
    x, xd = _subsample(demos, max_points - 1)
    d = x.shape[1]
    gx = np.vstack([x, np.zeros((1, d))]) / radius
    gy = np.vstack([xd, np.zeros((1, d))]) / vscale
    return gx, gy, np.r_[np.ones(len(x)), 0.0]


def _thinned(gx: np.ndarray, gy: np.ndarray, noisy: np.ndarray, count: int):
    """The training set the hyperparameters are fitted on: ``count`` evenly spaced points of it, the
    goal (last, noise-free) always among them; all of it when count is 0 or not smaller.

    The marginal likelihood costs a Cholesky of the n x n kernel matrix per evaluation, about n³:
    on LASA's densely sampled demos every other point says almost nothing new about the lengthscales
    and the noise, so they are fitted on a thinned set and the posterior is then solved on all points."""
    n = len(gx)
    if count <= 0 or count >= n:
        return gx, gy, noisy
    keep = np.unique(np.r_[np.linspace(0, n - 2, count - 1).round().astype(int), n - 1])
    return gx[keep], gy[keep], noisy[keep]


def _box(demos, n: int) -> np.ndarray:
    """n states drawn uniformly (fixed seed) from the protocol's random-start box: the demos' bounds × 1.5."""
    lo, hi = demos.bounds
    centre, half = (lo + hi) / 2, (hi - lo) / 2 * 1.5
    return centre + np.random.default_rng(0).uniform(-1, 1, (n, demos.dim)) * half


def _subsample(demos, budget: int) -> tuple[np.ndarray, np.ndarray]:
    """Evenly spaced samples of every demo, first and last included, ``budget`` points at most in all."""
    per_demo = budget // len(demos)
    xs, xds = [], []
    for dm in demos:
        idx = np.unique(np.linspace(0, len(dm) - 1, min(per_demo, len(dm))).round().astype(int))
        xs.append(dm.x[idx])
        xds.append(dm.xd[idx])
    return np.concatenate(xs), np.concatenate(xds)
