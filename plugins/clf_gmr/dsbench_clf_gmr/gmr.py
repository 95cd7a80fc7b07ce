"""Gaussian mixture regression ẋ = E[ẋ | x] of a joint GMM over [x, ẋ], as closed-form tables.

Both the component log-responsibilities and the WSAQF terms are quadratic polynomials of x, so
one matrix product of the features φ(x) = [vec(x xᵀ), x, 1] evaluates all of them; this keeps
the single-state query to a handful of numpy calls.
"""

from __future__ import annotations

import numpy as np
from sklearn.mixture import GaussianMixture


def features(x: np.ndarray) -> np.ndarray:
    """φ(x) = [vec(x xᵀ), x, 1] for the rows of x: (n, d² + d + 1)."""
    n, d = x.shape
    out = np.empty((n, d * d + d + 1))
    out[:, : d * d] = (x[:, :, None] * x[:, None, :]).reshape(n, d * d)
    out[:, d * d : d * d + d] = x
    out[:, -1] = 1.0
    return out


def fit_gmm(x: np.ndarray, xd: np.ndarray, n_components: int, seed: int, reg_covar: float):
    """EM on [x, ẋ] (both already normalised); returns weights (K,), means (K, 2d), covariances (K, 2d, 2d)."""
    gmm = GaussianMixture(
        n_components=n_components, covariance_type="full", reg_covar=reg_covar,
        max_iter=500, n_init=1, init_params="kmeans", random_state=seed,
    )
    gmm.fit(np.hstack([x, xd]))
    return gmm.weights_, gmm.means_, gmm.covariances_


def gmr_tables(weights: np.ndarray, means: np.ndarray, covs: np.ndarray):
    """Tables of the regression: logits = φ(x) @ W up to a constant, and the affine maps A, b.

    W is (d² + d + 1, K): log π_k − ½ log det(2π Σ_xx) − ½ (x − μ_x)ᵀ Σ_xx⁻¹ (x − μ_x) expanded in φ;
    component k predicts ẋ = A_k x + b_k with A_k = Σ_ẋx Σ_xx⁻¹, b_k = μ_ẋ − A_k μ_x, and the
    regression is Σ_k h_k(x) (A_k x + b_k) with h = softmax(logits).
    """
    k, two_d = means.shape
    d = two_d // 2
    W = np.empty((d * d + d + 1, k))
    A = np.empty((k, d, d))
    b = np.empty((k, d))
    for j in range(k):
        mx, my = means[j, :d], means[j, d:]
        sxx, syx = covs[j, :d, :d], covs[j, d:, :d]
        prec = np.linalg.inv(sxx)
        prec = (prec + prec.T) / 2
        _, logdet = np.linalg.slogdet(2 * np.pi * sxx)
        W[: d * d, j] = -0.5 * prec.ravel()
        W[d * d : d * d + d, j] = prec @ mx
        W[-1, j] = np.log(weights[j]) - 0.5 * logdet - 0.5 * mx @ prec @ mx
        A[j] = syx @ prec
        b[j] = my - A[j] @ mx
    return W, A, b
