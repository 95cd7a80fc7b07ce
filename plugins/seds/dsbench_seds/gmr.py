"""Closed-form Gaussian mixture regression ẋ = Σ_k h_k(x) A_k x in numpy, for the control loop.

Everything per component is stacked into a few matrices at construction, so a query is five
small matrix products and elementwise operations whatever K, with no Python loop and no solve
(a single-state query is dominated by numpy's per-call overhead, so fewer calls is faster):

* z = x M − b stacks z_k = L_k⁻¹(x − μ_k) (Σ_k = L_k L_kᵀ), and (z ∘ z) G sums each
  block, scaled by −½: log π_k + log N(x; μ_k, Σ_k) up to a constant shared by all k;
* e R repeats each weight e_k d times and appends Σ_k e_k as a last column;
  (x Ā ∘ e R) S sums e_k A_k x over k.
"""

from __future__ import annotations

import numpy as np


class GMR:
    def __init__(self, priors: np.ndarray, means: np.ndarray, covs: np.ndarray, A: np.ndarray):
        K, d = means.shape
        kd = K * d
        Linv = np.linalg.inv(np.linalg.cholesky(covs))  # (K, d, d)
        self._m = np.ascontiguousarray(Linv.transpose(2, 0, 1).reshape(d, kd))  # column k*d+i: row i of L_k⁻¹
        self._b = np.einsum("kij,kj->ki", Linv, means).reshape(kd)
        blocks = np.repeat(np.eye(K), d, axis=0)  # (kd, K): row k*d+i -> column k
        self._g = -0.5 * blocks
        log_det = 2 * np.log(np.diagonal(np.linalg.cholesky(covs), axis1=1, axis2=2)).sum(1)
        c = np.log(priors) - 0.5 * log_det
        self._c = c - c.max()
        self._abar = np.ascontiguousarray(A.transpose(2, 0, 1).reshape(d, kd))  # x Ā: (A_k x)_i at k*d+i
        self._r = np.ascontiguousarray(np.hstack([blocks.T, np.ones((K, 1))]))  # (K, kd + 1)
        self._s = np.ascontiguousarray(np.tile(np.eye(d), (K, 1)))  # (kd, d): sums over k
        self._kd = kd

    def _weights(self, x: np.ndarray) -> np.ndarray:
        """exp(log-responsibility − its row maximum): unnormalised h, (n, K)."""
        z = x @ self._m
        z -= self._b
        z *= z
        logits = z @ self._g
        logits += self._c
        logits -= np.maximum.reduce(logits, 1, None, None, True)  # no underflow to 0/0 far away
        return np.exp(logits, out=logits)

    def responsibilities(self, x: np.ndarray) -> np.ndarray:
        """h_k(x), (n, K), for an (n, d) float array of states."""
        e = self._weights(x)
        return e / e.sum(axis=1, keepdims=True)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """ẋ, (n, d), for an (n, d) float array of states; exactly 0 at x = 0."""
        er = self._weights(x) @ self._r
        ax = x @ self._abar
        ax *= er[:, : self._kd]
        out = ax @ self._s
        out /= er[:, self._kd :]
        return out
