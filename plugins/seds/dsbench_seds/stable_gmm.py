"""The SEDS Gaussian mixture over [x, ẋ], parameterised so that its constraints hold by construction.

Component k is N([x; ẋ]; [μ_k; A_k μ_k], Σ_k) with

* Σ_x = L Lᵀ, L lower triangular with an exponentiated diagonal (Σ_x ≻ 0);
* A_k = −(B Bᵀ + margin·I) + (S − Sᵀ), B lower triangular, S strictly lower triangular, so
  A_k + A_kᵀ = −2(B Bᵀ + margin·I) ≺ 0 for every value of the parameters;
* Σ_ẋx = A_k Σ_x and Σ_ẋ = A_k Σ_x A_kᵀ + C Cᵀ, C lower triangular with an exponentiated
  diagonal: the Schur complement of Σ_x is C Cᵀ ≻ 0, so the joint Σ_k ≻ 0; the regression
  matrix Σ_ẋx Σ_x⁻¹ is A_k and the offset μ_ẋ − A_k μ_x is 0 (b_k = 0 in the goal frame);
* priors π = softmax(w), on the simplex.

Because the joint factorises as N(x; μ_k, Σ_x) · N(ẋ; A_k x, C Cᵀ), both objectives of the
original solver are cheap: ``mse`` (velocity error of the regression at the data) and
``likelihood`` (negative mean log-likelihood of the joint). Everything here works on one flat
float64 parameter vector so that scipy's L-BFGS can drive it with torch gradients.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class Mixture:
    """A SEDS mixture as plain arrays: what the regression and the model file need."""

    priors: np.ndarray  # (K,)
    means: np.ndarray  # (K, d) of x
    covs: np.ndarray  # (K, d, d) Σ_x
    A: np.ndarray  # (K, d, d)
    cond_covs: np.ndarray  # (K, d, d) covariance of ẋ given x in component k (C Cᵀ)

    def scaled(self, length: float, time: float) -> "Mixture":
        """The same mixture with positions multiplied by ``length`` and time by ``time``."""
        speed = length / time
        return Mixture(self.priors, self.means * length, self.covs * length ** 2, self.A / time,
                       self.cond_covs * speed ** 2)


class Parameterisation:
    """Flat vector θ <-> constrained mixture, for K components in d dimensions."""

    def __init__(self, n_components: int, dim: int, margin: float, reg: float):
        self.K, self.d, self.margin, self.reg = n_components, dim, margin, reg
        d = dim
        self._tril = np.tril_indices(d)
        self._strict_lower = np.tril_indices(d, -1)
        n_tril, n_off = len(self._tril[0]), len(self._strict_lower[0])
        sizes = {"w": 1, "mu": d, "L_off": n_off, "L_logdiag": d, "B": n_tril, "S": n_off,
                 "C_off": n_off, "C_logdiag": d}
        self._slices, start = {}, 0
        for key, size in sizes.items():
            self._slices[key] = slice(start, start + self.K * size)
            start += self.K * size
        self.size = start
        # constant scatter matrices: einsum with them builds triangular matrices differentiably
        self._E_tril = torch.from_numpy(_scatter(d, self._tril))
        self._E_off = torch.from_numpy(_scatter(d, self._strict_lower))

    def indices(self, keys) -> np.ndarray:
        return np.concatenate([np.arange(self.size)[self._slices[k]] for k in keys])

    # -- θ -> tensors -----------------------------------------------------------------------
    def _block(self, theta, key):
        return theta[self._slices[key]].reshape(self.K, -1)

    def _cholesky(self, theta, off_key, diag_key):
        off = torch.einsum("km,mij->kij", self._block(theta, off_key), self._E_off)
        return off + torch.diag_embed(torch.exp(self._block(theta, diag_key)))

    def unpack(self, theta: torch.Tensor):
        """log π (K,), μ (K, d), L (K, d, d), A (K, d, d), C (K, d, d) as torch tensors."""
        log_pi = torch.log_softmax(self._block(theta, "w")[:, 0], dim=0)
        mu = self._block(theta, "mu")
        eye = torch.eye(self.d, dtype=theta.dtype)
        F = self._cholesky(theta, "L_off", "L_logdiag")
        L = torch.linalg.cholesky(F @ F.transpose(1, 2) + self.reg * eye)
        B = torch.einsum("km,mij->kij", self._block(theta, "B"), self._E_tril)
        S = torch.einsum("km,mij->kij", self._block(theta, "S"), self._E_off)
        A = -(B @ B.transpose(1, 2) + self.margin * eye) + (S - S.transpose(1, 2))
        C = self._cholesky(theta, "C_off", "C_logdiag")
        return log_pi, mu, L, A, C

    def mixture(self, theta: np.ndarray) -> Mixture:
        with torch.no_grad():
            log_pi, mu, L, A, C = (t.numpy() for t in self.unpack(torch.from_numpy(theta)))
        return Mixture(np.exp(log_pi), mu.copy(), L @ L.transpose(0, 2, 1), A.copy(), C @ C.transpose(0, 2, 1))

    # -- mixture -> θ (the initialisation) ------------------------------------------------------
    def pack(self, priors, means, covs, A_free, cond_covs, sym_ceiling: float) -> np.ndarray:
        """θ of the nearest admissible mixture: A's symmetric part has its eigenvalues clipped
        to ≤ −sym_ceiling (kept clear of −margin so the B factor does not start at zero, where
        its gradient vanishes); the skew part is kept as it is."""
        d, K = self.d, self.K
        theta = np.zeros(self.size)
        put = lambda key, values: theta.__setitem__(self._slices[key], np.asarray(values).ravel())
        put("w", np.log(np.maximum(priors, 1e-12)))
        put("mu", means)
        w, V = np.linalg.eigh(covs - self.reg * np.eye(d))
        L = np.linalg.cholesky(V @ (np.maximum(w, 0.01 * self.reg + 1e-9)[..., None] * V.transpose(0, 2, 1)))
        put("L_off", L[:, self._strict_lower[0], self._strict_lower[1]])
        put("L_logdiag", np.log(np.diagonal(L, axis1=1, axis2=2)))
        B = np.empty((K, len(self._tril[0])))
        S = np.empty((K, len(self._strict_lower[0])))
        for k in range(K):
            sym = (A_free[k] + A_free[k].T) / 2
            w, V = np.linalg.eigh(sym)
            w = np.minimum(w, -max(sym_ceiling, 2 * self.margin))
            BBt = V @ np.diag(-w - self.margin) @ V.T
            B[k] = np.linalg.cholesky((BBt + BBt.T) / 2)[self._tril]
            skew = (A_free[k] - A_free[k].T) / 2  # = S − Sᵀ, S its strictly lower part
            S[k] = skew[self._strict_lower]
        put("B", B)
        put("S", S)
        C = np.linalg.cholesky(cond_covs)
        put("C_off", C[:, self._strict_lower[0], self._strict_lower[1]])
        put("C_logdiag", np.log(np.diagonal(C, axis1=1, axis2=2)))
        return theta


def _scatter(d: int, index) -> np.ndarray:
    rows, cols = index
    E = np.zeros((len(rows), d, d))
    E[np.arange(len(rows)), rows, cols] = 1.0
    return E


def _log_gauss(y: torch.Tensor, mean: torch.Tensor, chol: torch.Tensor) -> torch.Tensor:
    """log N(y_n; mean_k(n), chol_k chol_kᵀ) as (K, n); y − mean broadcasts to (K, n, d)."""
    # the d×d inverses are tiny; one batched matmul beats a triangular solve over n columns
    z = (y - mean) @ torch.linalg.inv(chol).transpose(1, 2)
    d = chol.shape[-1]
    log_det = torch.log(torch.diagonal(chol, dim1=1, dim2=2)).sum(1)
    return -0.5 * (z ** 2).sum(2) - log_det[:, None] - 0.5 * d * math.log(2 * math.pi)


def regression(param: Parameterisation, theta: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """ẋ = Σ_k h_k(x) A_k x, the GMR of the mixture (what the learner's numpy predict computes)."""
    log_pi, mu, L, A, _ = param.unpack(theta)
    h = torch.softmax(log_pi[:, None] + _log_gauss(x, mu[:, None], L), dim=0)  # (K, n)
    return (h[:, :, None] * (x @ A.transpose(1, 2))).sum(0)


def objective(param: Parameterisation, kind: str, theta: torch.Tensor, x: torch.Tensor,
              xd: torch.Tensor) -> torch.Tensor:
    """The loss to minimise: ``mse``, the mean squared velocity error of the regression, or
    ``likelihood``, the negative mean log-likelihood of [x, ẋ]."""
    if kind == "mse":
        return ((regression(param, theta, x) - xd) ** 2).sum(1).mean()
    log_pi, mu, L, A, C = param.unpack(theta)
    log_joint = (log_pi[:, None] + _log_gauss(x, mu[:, None], L)
                 + _log_gauss(xd, x @ A.transpose(1, 2), C))
    return -torch.logsumexp(log_joint, dim=0).mean()
