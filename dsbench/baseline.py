"""The ``linear`` baseline: ẋ = A x with A + Aᵀ ≺ 0, so V(x) = ½‖x‖² certifies global stability.

A is fitted by least squares on the demo velocities, parameterised as
A = −(L Lᵀ + margin·I) + (S − Sᵀ) so the constraint holds by construction, and solved with
L-BFGS from the projection of the unconstrained solution.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from dsbench.learner import Learner


class LinearDS(Learner):
    name = "linear"
    certified = True
    param_docs = {
        "margin": "m in A + Aᵀ ≼ −2m·I: how strictly the flow contracts, in 1 / (the data's time unit)",
        "max_iter": "L-BFGS iterations of the least-squares fit of A",
    }

    def __init__(self, *, margin: float = 1e-3, max_iter: int = 500):
        self.margin = margin
        self.max_iter = max_iter

    def fit(self, demos) -> "LinearDS":
        x, xd = demos.stacked()
        d = x.shape[1]
        scale = max(float(np.abs(x).max()), 1e-12)
        xs = x / scale  # the fit is scale invariant; this keeps L-BFGS well conditioned
        tril = np.tril_indices(d)
        n_l = len(tril[0])

        def unpack(theta):
            L = np.zeros((d, d))
            L[tril] = theta[:n_l]
            S = theta[n_l:].reshape(d, d)
            return L, S, -(L @ L.T + self.margin * np.eye(d)) + (S - S.T)

        def loss(theta):
            L, S, A = unpack(theta)
            r = xs @ A.T - xd / scale
            g_a = 2.0 * r.T @ xs / len(xs)
            g_s = g_a - g_a.T
            g_l = -(g_a + g_a.T) @ L
            return float((r ** 2).sum() / len(xs)), np.concatenate([g_l[tril], g_s.ravel()])

        a_ls = np.linalg.lstsq(xs, xd / scale, rcond=None)[0].T
        sym, skew = (a_ls + a_ls.T) / 2, (a_ls - a_ls.T) / 2
        w, v = np.linalg.eigh(sym)
        neg = v @ np.diag(np.maximum(-w, self.margin)) @ v.T  # nearest −(L Lᵀ) to the LS solution
        try:
            L0 = np.linalg.cholesky(np.maximum(neg - self.margin * np.eye(d), 0) + 1e-9 * np.eye(d))
        except np.linalg.LinAlgError:
            L0 = np.eye(d)
        theta0 = np.concatenate([L0[tril], (skew / 2).ravel()])
        res = minimize(loss, theta0, jac=True, method="L-BFGS-B", options={"maxiter": self.max_iter})
        self.A_ = unpack(res.x)[2]
        self.dim_ = d
        return self

    def predict(self, x):
        x = self.check_input(x)
        return x @ self.A_.T

    def lyapunov(self, x):
        x = self.check_input(x)
        return 0.5 * np.einsum("ij,ij->i", x, x)

    def state_dict(self):
        return {"A": self.A_}

    def load_state_dict(self, state):
        self.A_ = np.asarray(state["A"], dtype=float)
