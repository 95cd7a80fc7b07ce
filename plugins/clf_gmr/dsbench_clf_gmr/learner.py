"""CLF-GMR (Khansari-Zadeh & Billard 2014): a GMR nominal model corrected online by a learned
control Lyapunov function.

    f(x) = f̂(x) + u(x),   u = −(∇Vᵀf̂ + ρ(x)) ∇V / ‖∇V‖²  where ∇Vᵀf̂ + ρ(x) > 0, else 0

so that dV/dt = ∇Vᵀf ≤ −ρ(x) everywhere, with ρ(x) = ρ₀ (1 − exp(−κ₀‖x̃‖²)) ‖∇Ṽ(x̃)‖ and V the
WSAQF of :mod:`dsbench_clf_gmr.wsaqf`.

Units. Everything is learned in normalised coordinates x̃ = x / s, s = ``scale_`` the largest
distance of a demo state from the goal; time stays in the data's unit. V is dimensionless, κ₀
is dimensionless (per normalised length squared), ρ₀ is a speed in normalised lengths per time
unit: the corrected flow always moves down V at least at ρ₀(1 − e^{−κ₀‖x̃‖²}) · s per time
unit along −∇V/‖∇V‖ (with the defaults, at most 0.095 s per second at the demos' edge).

Two additions to the paper, both needed for 100% convergence under Euler integration:

* goal blend: f̂ = GMR + w (−r x − GMR), w = exp(−‖x̃‖² / goal_radius²), r = ``goal_rate_`` the
  demos' own final-approach rate (least squares ẋ ≈ −r x inside goal_radius). A GMR does not
  vanish at the goal (typically GMR(0) is several mm/s on LASA and carries the motion past
  it); the blend makes f̂(0) = 0 exactly and the goal a local exponential attractor that V
  certifies (∇Vᵀx > 0), without which ρ, which vanishes like ‖x‖² · ‖∇V‖, leaves reproductions
  creeping or chattering millimetres short of the goal.
* speed restoration (``restore_speed``): where the correction acts, the corrected velocity is
  scaled up to the nominal speed, f = max(1, ‖f̂‖ / ‖f̂ + u‖)(f̂ + u). A positive factor ≥ 1 keeps
  dV/dt ≤ −ρ (it only multiplies a negative number by α ≥ 1) and is continuous where the
  correction switches on (α = 1 there). Without it, wherever the GMR points uphill of V (off the
  demos, where it extrapolates) the corrected flow slides at the tiny speed ρ / ‖∇V‖ and random
  starts stall far from the goal.
"""

from __future__ import annotations

import numpy as np

from dsbench.learner import Learner
from dsbench_clf_gmr.gmr import features, fit_gmm, gmr_tables
from dsbench_clf_gmr.kernel import SCALARS, predict_one
from dsbench_clf_gmr.wsaqf import fit_wsaqf, wsaqf_tables

W_BAR = 1e-4  # the paper's bonus weight on ψ < 0
GOAL_EXCLUSION = 0.02  # (normalised) demo states this close to the goal carry no direction: left out of the V fit
REG_COVAR = 1e-5  # EM covariance floor in normalised units (the data spans about 1)
MAX_FIT_POINTS = 1500  # demo states used by the V fit, evenly strided


class CLFGMR(Learner):
    """GMR motion model stabilised by a learned WSAQF control Lyapunov function.

    n_components: K, Gaussians of the GMR; n_asym: L, asymmetric terms of V; rho0, kappa0: the
    decrease margin ρ (units in the module docstring); floor: η, the eigenvalue floor of every P
    (see wsaqf); restore_speed, goal_radius (normalised): the two additions above; max_iter:
    L-BFGS iterations per start of the V fit; n_restarts: starts of the V fit (the best
    objective wins); seed: EM initialisation and the starts of the V fit.
    """

    name = "clf_gmr"
    certified = True
    param_docs = {  # symbols and units: the module and class docstrings
        "n_components": "K, Gaussians of the GMR nominal model",
        "n_asym": "L, asymmetric terms of the WSAQF Lyapunov function V",
        "rho0": "ρ₀ of the decrease margin ρ, a speed in normalised lengths per time unit",
        "kappa0": "κ₀ of the decrease margin ρ (per normalised length squared)",
        "floor": "η, the eigenvalue floor of every P of V",
        "restore_speed": "scale the corrected velocity back up to the nominal speed",
        "min_rate": "floor of the exponential decrease rate of V (dV/dt ≤ −2·rate·V), per mean demo duration",
        "min_cos": "where the correction acts, the corrected velocity makes at least this cosine with −∇V",
        "goal_radius": "radius (normalised) of the blend to the demos' final-approach rate at the goal",
        "max_iter": "L-BFGS iterations per start of the V fit",
        "n_restarts": "starts of the V fit (the best objective wins)",
        "seed": "seeds the EM initialisation and the starts of the V fit",
    }

    def __init__(self, *, n_components: int = 10, n_asym: int = 3, rho0: float = 1.0, kappa0: float = 0.1,
                 floor: float = 0.1, restore_speed: bool = True, goal_radius: float = 0.1,
                 min_rate: float = 0.0, min_cos: float = 0.1, max_iter: int = 500, n_restarts: int = 4, seed: int = 0):
        self.n_components = n_components
        self.n_asym = n_asym
        self.rho0 = rho0
        self.kappa0 = kappa0
        self.restore_speed = restore_speed
        self.floor = floor
        self.goal_radius = goal_radius
        self.min_rate = min_rate
        self.min_cos = min_cos
        self.max_iter = max_iter
        self.n_restarts = n_restarts
        self.seed = seed

    # -- fitting ------------------------------------------------------------------------------
    def fit(self, demos) -> "CLFGMR":
        x, xd = demos.stacked()
        rng = np.random.default_rng(self.seed)
        scale = float(np.linalg.norm(x, axis=1).max())
        if scale <= 0:
            raise ValueError(f"{demos.name}: every demo state is at the goal; nothing to learn")
        speed = np.linalg.norm(xd, axis=1)
        duration = float(np.mean([d.t[-1] - d.t[0] for d in demos]))
        vscale = float(np.sqrt(np.mean(speed ** 2))) or 1.0
        xs = x / scale
        self.gmm_weights_, self.gmm_means_, self.gmm_covariances_ = fit_gmm(
            xs, xd / vscale, self.n_components, self.seed, REG_COVAR)

        keep = np.nonzero((np.linalg.norm(xs, axis=1) > GOAL_EXCLUSION) & (speed > 1e-3 * speed.max()))[0]
        keep = keep[:: max(1, -(-len(keep) // MAX_FIT_POINTS))]
        self.P_, self.mu_, self.objective_ = fit_wsaqf(
            xs[keep], xd[keep], n_asym=self.n_asym, max_iter=self.max_iter,
            n_restarts=self.n_restarts, w_bar=W_BAR, floor=self.floor, rng=rng)
        near = np.linalg.norm(xs, axis=1) < self.goal_radius
        rate = -np.einsum("ij,ij->", x[near], xd[near]) / max(np.einsum("ij,ij->", x[near], x[near]), 1e-300)
        self.goal_rate_ = max(rate, 1.0 / duration)
        self.decay_rate_ = self.min_rate / duration
        self.scale_, self.vscale_ = scale, vscale
        self.dim_ = x.shape[1]
        self._build()
        return self

    def _build(self) -> None:
        """Query-time tables from the learned state (the same code after fit and after load)."""
        d, K, L = self.gmm_means_.shape[1] // 2, len(self.gmm_weights_), len(self.mu_)
        W, A, b = gmr_tables(self.gmm_weights_, self.gmm_means_, self.gmm_covariances_)
        G = wsaqf_tables(self.P_, self.mu_)
        r2 = np.zeros((d * d + d + 1, 1))
        r2[: d * d, 0] = np.eye(d).ravel()
        # φ(x̃) @ Z = [GMR logits (K), g_1..g_L, x̃ᵀP⁰x̃, ‖x̃‖²]
        self._Z = np.hstack([W, G, r2])
        # ([h, max(g, 0)] ⊗ [x̃, 1]) @ M = [f̂ before the goal bump, ∇_x V] in data units. The 2P⁰x̃
        # term of ∇V rides on the GMR blocks because the responsibilities h sum to one.
        M = np.zeros(((K + L) * (d + 1), 2 * d))
        inv_s = 1.0 / self.scale_
        for k in range(K):
            r = k * (d + 1)
            M[r : r + d, :d] = self.vscale_ * A[k].T
            M[r + d, :d] = self.vscale_ * b[k]
            M[r : r + d, d:] = 2.0 * inv_s * self.P_[0]
        for l in range(L):
            r = (K + l) * (d + 1)
            Pl = self.P_[l + 1]
            M[r : r + d, d:] = 4.0 * inv_s * Pl
            M[r + d, d:] = -2.0 * inv_s * (Pl @ self.mu_[l])
        self._M = M
        self._K, self._L, self._inv_s = K, L, inv_s
        self._rho_s = self.rho0 * self.scale_
        self._goal_rate = -self.goal_rate_
        self._bump = 1.0 / self.goal_radius ** 2
        self._decay2 = 2.0 * self.decay_rate_
        scalars = dict(inv_s=inv_s, bump=self._bump, goal_rate=self._goal_rate, rho_s=self._rho_s,
                       kappa0=self.kappa0, decay2=self._decay2, min_cos=self.min_cos,
                       restore_speed=float(bool(self.restore_speed)), K=K)
        self._c = np.array([scalars[k] for k in SCALARS], dtype=float)  # the single-state kernel's scalars

    def set_params(self, **params) -> "CLFGMR":
        super().set_params(**params)
        if getattr(self, "_Z", None) is not None:  # the kernel's scalars hold rho0, kappa0, min_cos, ...
            self._build()
        return self

    # -- query ----------------------------------------------------------------------------------
    def _fields(self, x: np.ndarray):
        """f̂ and ∇V (data units), the table products z, max(g, 0) and ‖x̃‖² at the rows of a checked x."""
        n, d = x.shape
        K, L = self._K, self._L
        phi = features(x * self._inv_s)
        z = phi @ self._Z
        logit = z[:, :K]
        h = np.exp(logit - logit.max(axis=1, keepdims=True))
        h /= h.sum(axis=1, keepdims=True)
        gp = np.maximum(z[:, K : K + L], 0.0)
        a = np.concatenate([h, gp], axis=1)
        out = (a[:, :, None] * phi[:, None, d * d :]).reshape(n, -1) @ self._M
        r2 = z[:, -1]
        gmr = out[:, :d]
        w = np.exp(-self._bump * r2)[:, None]
        fhat = gmr + w * (self._goal_rate * x - gmr)
        return fhat, out[:, d:], z, gp, r2

    def _margin(self, fhat, grad, r2, V):
        """ρ(x): the paper's margin, raised to 2·decay_rate_·V and to min_cos·‖∇V‖‖f̂‖."""
        n2 = np.einsum("ij,ij->i", grad, grad)
        rho = -self._rho_s * np.expm1(-self.kappa0 * r2) * np.sqrt(n2)
        rho = np.maximum(rho, self._decay2 * V)
        if self.min_cos > 0:
            rho = np.maximum(rho, self.min_cos * np.sqrt(n2 * np.einsum("ij,ij->i", fhat, fhat)))
        return rho, n2

    def _correction(self, fhat, grad, r2, V):
        vdot = np.einsum("ij,ij->i", grad, fhat)
        rho, n2 = self._margin(fhat, grad, r2, V)
        lam = np.maximum(vdot + rho, 0.0)
        np.divide(lam, n2, out=lam, where=n2 > 0)  # ∇V = 0 only at the goal, where lam is 0 already
        u = -lam[:, None] * grad
        if self.restore_speed:
            fc = fhat + u
            nf = np.sqrt(np.einsum("ij,ij->i", fhat, fhat))
            nc = np.sqrt(np.einsum("ij,ij->i", fc, fc))
            alpha = np.ones_like(nf)
            np.divide(nf, nc, out=alpha, where=nc > 0)
            np.maximum(alpha, 1.0, out=alpha)
            u = alpha[:, None] * fc - fhat
        return u

    def predict(self, x):
        x = self.check_input(x)
        if len(x) == 1:  # the control loop's call: one compiled kernel on the tables of _build
            return predict_one(x, self._Z, self._M, self._c)
        fhat, grad, z, gp, r2 = self._fields(x)
        return fhat + self._correction(fhat, grad, r2, self._V(z, gp))

    def nominal(self, x):
        """The GMR velocity f̂(x) blended into −goal_rate_·x near the goal, before the correction (data units)."""
        x = self.check_input(x)
        return self._fields(x)[0]

    def correction(self, x):
        """The stabilising command u(x) = predict(x) − nominal(x) (data units)."""
        x = self.check_input(x)
        fhat, grad, z, gp, r2 = self._fields(x)
        return self._correction(fhat, grad, r2, self._V(z, gp))

    def lyapunov(self, x):
        """V(x) = x̃ᵀP⁰x̃ + Σ_l max(g_l(x̃), 0)², x̃ = x / scale_ (dimensionless)."""
        x = self.check_input(x)
        _, _, z, gp, _ = self._fields(x)
        return self._V(z, gp)

    def _V(self, z, gp):
        return z[:, self._K + self._L] + np.einsum("ij,ij->i", gp, gp)

    def lyapunov_grad(self, x):
        """∇_x V(x) in 1 / (data length unit)."""
        x = self.check_input(x)
        return self._fields(x)[1]

    def decrease_margin(self, x):
        """ρ(x) in V per time unit: the corrected flow guarantees dV/dt ≤ −ρ(x)."""
        x = self.check_input(x)
        fhat, grad, z, gp, r2 = self._fields(x)
        return self._margin(fhat, grad, r2, self._V(z, gp))[0]

    # -- model files ----------------------------------------------------------------------------
    def state_dict(self):
        return {
            "gmm_weights": self.gmm_weights_, "gmm_means": self.gmm_means_,
            "gmm_covariances": self.gmm_covariances_, "P": self.P_, "mu": self.mu_,
            "scale": np.array(self.scale_), "vscale": np.array(self.vscale_),
            "goal_rate": np.array(self.goal_rate_), "decay_rate": np.array(self.decay_rate_),
            "objective": np.array(self.objective_),
        }

    def load_state_dict(self, state):
        self.gmm_weights_ = np.asarray(state["gmm_weights"], dtype=float)
        self.gmm_means_ = np.asarray(state["gmm_means"], dtype=float)
        self.gmm_covariances_ = np.asarray(state["gmm_covariances"], dtype=float)
        self.P_ = np.asarray(state["P"], dtype=float)
        self.mu_ = np.asarray(state["mu"], dtype=float)
        self.scale_ = float(state["scale"])
        self.vscale_ = float(state["vscale"])
        self.goal_rate_ = float(state["goal_rate"])
        self.decay_rate_ = float(state.get("decay_rate", 0.0))  # 0: a model file from before 0.2.0
        self.objective_ = float(state["objective"])
        self._build()
