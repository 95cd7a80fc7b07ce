"""Closed-form Gaussian mixture regression ẋ = Σ_k h_k(x) A_k x, compiled with numba for the control loop.

A single-state query through numpy costs a dozen array calls of about a microsecond each
whatever the arithmetic; one compiled loop over the components does the same work in one call.
Per component it needs L_k⁻¹ (Σ_k = L_k L_kᵀ), L_k⁻¹μ_k and log π_k − ½ log det Σ_k, all
prepared at construction, so a query solves nothing:

    log h_k(x) = c_k − ½ ‖L_k⁻¹x − L_k⁻¹μ_k‖² − log Σ_j (…),

with the row maximum subtracted before exp, so far from every component the weights do not
underflow to 0/0.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _log_weights(x, linv, linv_mu, c, logit):
    """logit[k] = log π_k + log N(x; μ_k, Σ_k) − its maximum over k (up to a shared constant)."""
    K, d = linv_mu.shape
    best = -np.inf
    for k in range(K):
        s = 0.0
        for i in range(d):
            z = -linv_mu[k, i]
            for j in range(d):
                z += linv[k, i, j] * x[j]
            s += z * z
        logit[k] = c[k] - 0.5 * s
        best = max(best, logit[k])
    for k in range(K):
        logit[k] -= best


@numba.njit(cache=True)
def _regress(x, linv, linv_mu, c, A, out):
    n, d = x.shape
    logit = np.empty(len(c))
    for r in range(n):
        _log_weights(x[r], linv, linv_mu, c, logit)
        total = 0.0
        for i in range(d):
            out[r, i] = 0.0
        for k in range(len(c)):
            e = np.exp(logit[k])
            total += e
            for i in range(d):
                a = 0.0
                for j in range(d):
                    a += A[k, i, j] * x[r, j]
                out[r, i] += e * a
        for i in range(d):
            out[r, i] /= total
    return out


@numba.njit(cache=True)
def _responsibilities(x, linv, linv_mu, c, out):
    logit = np.empty(len(c))
    for r in range(x.shape[0]):
        _log_weights(x[r], linv, linv_mu, c, logit)
        total = 0.0
        for k in range(len(c)):
            out[r, k] = np.exp(logit[k])
            total += out[r, k]
        for k in range(len(c)):
            out[r, k] /= total
    return out


class GMR:
    def __init__(self, priors: np.ndarray, means: np.ndarray, covs: np.ndarray, A: np.ndarray):
        chol = np.linalg.cholesky(covs)
        self._linv = np.ascontiguousarray(np.linalg.inv(chol))  # (K, d, d)
        self._linv_mu = np.ascontiguousarray(np.einsum("kij,kj->ki", self._linv, means))
        log_det = 2 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(1)
        self._c = np.ascontiguousarray(np.log(priors) - 0.5 * log_det)
        self._A = np.ascontiguousarray(A, dtype=float)

    def responsibilities(self, x: np.ndarray) -> np.ndarray:
        """h_k(x), (n, K), for an (n, d) float array of states."""
        x = np.ascontiguousarray(x)
        return _responsibilities(x, self._linv, self._linv_mu, self._c, np.empty((len(x), len(self._c))))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """ẋ, (n, d), for an (n, d) float array of states; exactly 0 at x = 0."""
        x = np.ascontiguousarray(x)
        return _regress(x, self._linv, self._linv_mu, self._c, self._A, np.empty(x.shape))
