"""SEDS (Khansari-Zadeh & Billard 2011): a Gaussian mixture over [x, ẋ] whose regression
ẋ = Σ_k h_k(x) A_k x is globally asymptotically stable at the goal because A_k + A_kᵀ ≺ 0.

V(x) = ½‖x‖² certifies it: V̇ = Σ_k h_k(x) xᵀ A_k x < 0 for x ≠ 0, the h_k being a convex
combination. Training runs in coordinates scaled by one scalar for positions and one for time:
neither changes which V certifies the model (a per-axis scaling would).

Fitting: EM (scikit-learn) on [x, ẋ], projection onto the admissible set, then L-BFGS with torch
gradients on the A_k (and, for ``likelihood``, the conditional covariances) with the EM
Gaussians held fixed; ``optimise="all"`` then continues over priors, means and covariances
too, as the original solver does. On LASA the second stage lowers the velocity error but
worsens the reproductions (README), so it is not the default.
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch
from scipy.optimize import minimize
from sklearn.mixture import GaussianMixture
from tqdm.auto import tqdm

from dsbench.errors import ModelFileError
from dsbench.learner import Learner
from dsbench_seds.gmr import GMR
from dsbench_seds.stable_gmm import Mixture, Parameterisation, objective, regression

OBJECTIVES = ("mse", "likelihood")
OPTIMISE = ("dynamics", "all")
#: reg_covar of the EM initialisation (scaled coordinates), also Σ_x's floor in "dynamics"
EM_REG = 1e-6
#: floor added to Σ_x when the covariances are optimised, so no Gaussian collapses onto a
#: line of demo points to fit velocities there (scaled coordinates: rms distance to goal 1)
COV_FLOOR = 1e-2
#: the initial symmetric parts are clipped to eigenvalues <= −SYM_CEILING (scaled coordinates)
SYM_CEILING = 0.1
#: the contraction-rate penalty (``min_rate``) is evaluated at this many states drawn uniformly
#: in the demos' bounding box (goal included) scaled VIRTUAL_BOX times about its centre, with
#: this weight next to the velocity error (both in scaled units)
N_VIRTUAL = 500
VIRTUAL_BOX = 2.0
VIRTUAL_WEIGHT = 1.0
_STATE_KEYS = ("priors", "means", "covs", "A", "cond_covs")


class SEDS(Learner):
    """Stable estimator of dynamical systems; see the package README for the method."""

    name = "seds"
    certified = True
    param_docs = {
        "n_components": "K, Gaussians of the mixture over [x, ẋ]",
        "objective": '"mse" (velocity error) or "likelihood": what L-BFGS minimises',
        "optimise": '"dynamics" (the A_k only) or "all" (also priors, means, covariances, as the original)',
        "max_iter": "L-BFGS iterations",
        "tol": "L-BFGS relative tolerance on the objective (ftol)",
        "margin": "eigenvalue margin keeping every A_k + A_kᵀ ≺ 0 strictly",
        "min_rate": "floor of every A_k's contraction rate (−eig of its symmetric part), per mean demo duration",
        "seed": "seeds the EM initialisation",
        "subsample": "fit on every k-th demo sample",
        "verbose": "show the optimiser's progress bar on a terminal",
    }

    def __init__(self, *, n_components: int = 8, objective: str = "mse", optimise: str = "dynamics",
                 max_iter: int = 1000, tol: float = 1e-8, margin: float = 1e-3, min_rate: float = 0.5,
                 seed: int = 0, subsample: int = 4, verbose: bool = True):
        self.n_components = n_components
        self.objective = objective
        self.optimise = optimise
        self.max_iter = max_iter
        self.tol = tol
        self.margin = margin
        self.min_rate = min_rate
        self.seed = seed
        self.subsample = subsample
        self.verbose = verbose

    def _check_params(self) -> None:
        if self.objective not in OBJECTIVES:
            raise ValueError(f"seds: objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if self.optimise not in OPTIMISE:
            raise ValueError(f"seds: optimise must be one of {OPTIMISE}, got {self.optimise!r}")
        for key, low in (("n_components", 1), ("max_iter", 0), ("subsample", 1)):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"seds: {key} must be an integer >= {low}, got {value!r}")
        for key in ("tol", "margin"):
            if not getattr(self, key) > 0:
                raise ValueError(f"seds: {key} must be positive, got {getattr(self, key)!r}")
        if isinstance(self.min_rate, bool) or not self.min_rate >= 0:
            raise ValueError(f"seds: min_rate must be >= 0, got {self.min_rate!r}")

    def fit(self, demos) -> "SEDS":
        self._check_params()
        x = np.concatenate([d.x[:: self.subsample] for d in demos])
        xd = np.concatenate([d.xd[:: self.subsample] for d in demos])
        n, d = x.shape
        K = int(self.n_components)
        if n < 2 * K:
            raise ValueError(f"seds: {n} training samples are too few for {K} components; "
                             "lower n_components or subsample")
        length = float(np.sqrt(np.mean(np.sum(x ** 2, axis=1))))
        speed = float(np.sqrt(np.mean(np.sum(xd ** 2, axis=1))))
        if not (length > 0 and speed > 0):
            raise ValueError("seds: the demos do not move (zero positions or velocities)")
        xs, xds = x / length, xd / speed
        # the scaled time unit is length / speed; the floor on the contraction rate is per demo duration
        duration = float(np.mean([dm.t[-1] - dm.t[0] for dm in demos]))
        rate = float(self.min_rate) * (length / speed) / duration
        lo, hi = xs.min(0), xs.max(0)
        lo, hi = np.minimum(lo, 0), np.maximum(hi, 0)
        rng = np.random.default_rng(self.seed)
        self._virtual = ((lo + hi) / 2 + rng.uniform(-1, 1, (N_VIRTUAL, d)) * (hi - lo) / 2 * VIRTUAL_BOX, rate)

        param = Parameterisation(K, d, self.margin, EM_REG if self.optimise == "dynamics" else COV_FLOOR)
        theta = self._initial_theta(param, xs, xds)
        dynamics = ["B", "S"] + (["C_off", "C_logdiag"] if self.objective == "likelihood" else [])
        stages = [("dynamics", dynamics)]
        if self.optimise == "all":
            stages.append(("all", ["w", "mu", "L_off", "L_logdiag"] + dynamics))
        with _single_thread():
            for label, keys in stages:
                theta, self.n_iter_, self.loss_ = self._optimise(param, theta, xs, xds, param.indices(keys), label)
        mixture = param.mixture(theta).scaled(length, length / speed)
        self.load_state_dict({key: getattr(mixture, key) for key in _STATE_KEYS}
                             | {"n_iter": np.array(self.n_iter_), "loss": np.array(self.loss_)})
        self.dim_ = d
        return self

    def _initial_theta(self, param: Parameterisation, x: np.ndarray, xd: np.ndarray) -> np.ndarray:
        """The EM fit of an unconstrained GMM on [x, ẋ], moved to the nearest admissible point."""
        d = x.shape[1]
        gmm = GaussianMixture(self.n_components, covariance_type="full", reg_covar=EM_REG,
                              random_state=self.seed).fit(np.hstack([x, xd]))
        cov = gmm.covariances_
        sxx, sdx, sdd = cov[:, :d, :d], cov[:, d:, :d], cov[:, d:, d:]
        A_free = sdx @ np.linalg.inv(sxx)
        cond = sdd - A_free @ sxx @ A_free.transpose(0, 2, 1)
        cond = (cond + cond.transpose(0, 2, 1)) / 2 + EM_REG * np.eye(d)
        return param.pack(gmm.weights_, gmm.means_[:, :d], sxx, A_free, cond, SYM_CEILING)

    def _optimise(self, param: Parameterisation, theta0: np.ndarray, x: np.ndarray, xd: np.ndarray,
                  free: np.ndarray, label: str):
        """L-BFGS over the entries ``free`` of θ, the others held at theta0."""
        xt, xdt = torch.from_numpy(x), torch.from_numpy(xd)
        zt = torch.from_numpy(self._virtual[0]); rate = self._virtual[1]
        z2 = (zt ** 2).sum(1)
        full = theta0.copy()
        last = [float("nan")]

        def loss_and_grad(z):
            full[free] = z
            t = torch.from_numpy(full).requires_grad_(True)
            loss = objective(param, self.objective, t, xt, xdt)
            if rate > 0:
                radial = -(zt * regression(param, t, zt)).sum(1) / z2
                loss = loss + VIRTUAL_WEIGHT * (torch.relu(rate - radial) ** 2).mean()
            (grad,) = torch.autograd.grad(loss, t)
            last[0] = float(loss.detach())
            return last[0], grad.numpy()[free]

        if self.max_iter == 0:
            return theta0, 0, loss_and_grad(theta0[free])[0]
        with tqdm(total=self.max_iter, desc=f"seds {self.objective} ({label})", unit="it", leave=False,
                  disable=None if self.verbose else True) as bar:
            def step(_):
                bar.update(1)
                bar.set_postfix_str(f"loss {last[0]:.6g}", refresh=False)

            res = minimize(loss_and_grad, theta0[free], jac=True, method="L-BFGS-B", callback=step,
                           options={"maxiter": self.max_iter, "ftol": self.tol, "gtol": 1e-10})
        full[free] = res.x
        return full, int(res.nit), float(res.fun)

    # -- the regression ---------------------------------------------------------------------
    def predict(self, x):
        x = self.check_input(x)
        return self._gmr(x)

    def lyapunov(self, x):
        x = self.check_input(x)
        return 0.5 * np.einsum("ij,ij->i", x, x)

    def responsibilities(self, x) -> np.ndarray:
        """h_k(x), (n, K): which Gaussian drives the flow where."""
        x = self.check_input(x)
        return self._gmr.responsibilities(x)

    # -- model files ------------------------------------------------------------------------
    def state_dict(self):
        return {"priors": self.priors_, "means": self.means_, "covs": self.covariances_, "A": self.A_,
                "cond_covs": self.cond_covariances_, "n_iter": np.array(self.n_iter_),
                "loss": np.array(self.loss_)}

    def load_state_dict(self, state):
        missing = [k for k in _STATE_KEYS if k not in state]
        if missing:
            raise ModelFileError(f"seds model file lacks {missing}")
        m = Mixture(*(np.asarray(state[k], dtype=float) for k in _STATE_KEYS))
        K, d = m.means.shape
        if m.priors.shape != (K,) or any(a.shape != (K, d, d) for a in (m.covs, m.A, m.cond_covs)):
            raise ModelFileError(f"seds model file has inconsistent shapes for {K} components in {d}-D")
        self.priors_, self.means_, self.covariances_, self.A_, self.cond_covariances_ = (
            m.priors, m.means, m.covs, m.A, m.cond_covs)
        self.n_iter_ = int(state.get("n_iter", 0))
        self.loss_ = float(state.get("loss", np.nan))
        self._gmr = GMR(m.priors, m.means, m.covs, m.A)


@contextlib.contextmanager
def _single_thread():
    """The tensors are small: threads buy nothing, and one thread makes the fit reproducible
    whatever the machine's thread count."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
