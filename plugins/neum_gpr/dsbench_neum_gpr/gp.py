"""Exact GP regression of the demo velocities: one independent output per dimension.

The hyperparameters (RBF-ARD lengthscales, output scale, noise; one set per output) maximise the
exact marginal likelihood in gpytorch. The goal enters as a noise-free zero-velocity training
point, in the likelihood too (:class:`_GoalNoiseFree`). Once the hyperparameters are known, the
solve α = (K + Σ)⁻¹ y is done once in float64 and :class:`PosteriorMean` answers queries in numpy:
one kernel vector per output and a dot product, no torch at query time.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
from scipy.linalg import cho_factor, cho_solve

import gpytorch
from gpytorch.likelihoods.noise_models import HomoskedasticNoise
from gpytorch.utils.warnings import NumericalWarning
from linear_operator.operators import DiagLinearOperator

# keeps K + Σ positive definite where two training inputs coincide (the goal and a demo's end)
_JITTER = 1e-10


class _GoalNoiseFree(HomoskedasticNoise):
    """Homoskedastic noise on the demo points, none on the goal; only ever evaluated on the training inputs."""

    def __init__(self, noisy: torch.Tensor, batch_shape: torch.Size):
        super().__init__(batch_shape=batch_shape)
        self.register_buffer("noisy", noisy)

    def forward(self, *params, shape=None, **kwargs):
        return DiagLinearOperator(self.noise * self.noisy + _JITTER)


class _IndependentGP(gpytorch.models.ExactGP):
    def __init__(self, x: torch.Tensor, y: torch.Tensor, likelihood):
        super().__init__(x, y, likelihood)
        batch = torch.Size([y.shape[0]])
        self.mean_module = gpytorch.means.ZeroMean(batch_shape=batch)
        # wide boxes on normalised data (inputs and outputs O(1)): they only stop a line search
        # from stepping to an output scale so large that K + Σ is no longer numerically positive definite
        self.covar_module = gpytorch.kernels.ScaleKernel(
            gpytorch.kernels.RBFKernel(ard_num_dims=x.shape[1], batch_shape=batch,
                                       lengthscale_constraint=gpytorch.constraints.Interval(1e-3, 1e2)),
            batch_shape=batch, outputscale_constraint=gpytorch.constraints.Interval(1e-4, 1e3),
        )

    def forward(self, x):
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


def fit_hyperparameters(x: np.ndarray, y: np.ndarray, noisy: np.ndarray, *, iters: int,
                        lengthscale: float) -> dict[str, np.ndarray]:
    """Maximise the marginal likelihood of y (n, D) at x (n, d); ``noisy`` is False at the goal.

    Inputs and outputs should be normalised to O(1). Returns lengthscale (D, d), outputscale (D,),
    noise (D,).
    """
    D = y.shape[1]
    with torch.no_grad():
        tx = torch.as_tensor(x, dtype=torch.float64)
        ty = torch.as_tensor(y.T.copy(), dtype=torch.float64)
    likelihood = gpytorch.likelihoods.GaussianLikelihood(batch_shape=torch.Size([D]))
    likelihood.noise_covar = _GoalNoiseFree(torch.as_tensor(noisy, dtype=torch.float64), torch.Size([D]))
    model = _IndependentGP(tx, ty, likelihood).double()
    model.covar_module.base_kernel.lengthscale = torch.full((D, 1, x.shape[1]), lengthscale, dtype=torch.float64)
    model.covar_module.outputscale = torch.as_tensor(np.maximum((y ** 2).mean(axis=0), 1e-6), dtype=torch.float64)
    likelihood.noise = torch.full((D, 1), 1e-2, dtype=torch.float64)
    model.train()
    likelihood.train()
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, model)
    optimizer = torch.optim.LBFGS(model.parameters(), lr=1.0, max_iter=iters, max_eval=iters + iters // 4,
                                  history_size=20, tolerance_grad=1e-7, tolerance_change=1e-10,
                                  line_search_fn="strong_wolfe")

    def closure():
        optimizer.zero_grad()
        loss = -mll(model(tx), ty).sum()
        loss.backward()
        return loss

    # Cholesky, not CG/Lanczos: exact, and deterministic, at the sizes the point budget allows.
    # Line-search trials may be ill-conditioned; gpytorch's jitter retries handle them quietly.
    with gpytorch.settings.max_cholesky_size(100_000), warnings.catch_warnings():
        warnings.simplefilter("ignore", NumericalWarning)
        optimizer.step(closure)
    with torch.no_grad():
        return {
            "lengthscale": model.covar_module.base_kernel.lengthscale.reshape(D, -1).numpy().copy(),
            "outputscale": model.covar_module.outputscale.reshape(D).numpy().copy(),
            "noise": likelihood.noise_covar.noise.reshape(D).numpy().copy(),
        }


def rbf(xa: np.ndarray, xb: np.ndarray, lengthscale: np.ndarray, outputscale: float) -> np.ndarray:
    diff = (xa[:, None, :] - xb[None, :, :]) / lengthscale
    return outputscale * np.exp(-0.5 * np.einsum("ijk,ijk->ij", diff, diff))


def solve(x: np.ndarray, y: np.ndarray, noisy: np.ndarray, hyper: dict[str, np.ndarray]) -> np.ndarray:
    """α (D, n) = (K_j + Σ_j)⁻¹ y_j per output, with the likelihood's noise (none at the goal)."""
    alpha = np.empty((y.shape[1], len(x)))
    for j in range(y.shape[1]):
        K = rbf(x, x, hyper["lengthscale"][j], hyper["outputscale"][j])
        K[np.diag_indices_from(K)] += hyper["noise"][j] * noisy + _JITTER
        alpha[j] = cho_solve(cho_factor(K, lower=True), y[:, j])
    return alpha


class PosteriorMean:
    """m_j(x) = Σ_k s_j exp(−½‖(x − X_k)/ℓ_j‖²) α_jk for all outputs j at once.

    The exponent is expanded as x·(X_k/ℓ_j²) − ½‖x/ℓ_j‖² + c_jk so a query is one (d × Dn)
    product, one exp and one weighted sum; c_jk = −½‖X_k/ℓ_j‖² + log s_j is precomputed.
    """

    _CHUNK = 4_000_000  # elements of the (m, D, n) exponent per block: ~32 MB

    def __init__(self, x: np.ndarray, alpha: np.ndarray, lengthscale: np.ndarray, outputscale: np.ndarray):
        D, n = alpha.shape
        inv2 = 1.0 / lengthscale ** 2  # (D, d)
        self.proj = np.ascontiguousarray((x[None, :, :] * inv2[:, None, :]).reshape(D * n, -1).T)  # (d, Dn)
        self.const = (-0.5 * np.einsum("jnk,nk->jn", x[None, :, :] * inv2[:, None, :], x)
                      + np.log(outputscale)[:, None])  # (D, n)
        self.half_inv2 = 0.5 * inv2.T  # (d, D)
        self.alpha = alpha
        self.D, self.n = D, n

    def __call__(self, x: np.ndarray) -> np.ndarray:
        m = len(x)
        step = max(1, self._CHUNK // (self.D * self.n))
        if m <= step:
            return self._block(x)
        return np.concatenate([self._block(x[i : i + step]) for i in range(0, m, step)])

    def _block(self, x: np.ndarray) -> np.ndarray:
        e = (x @ self.proj).reshape(len(x), self.D, self.n)
        e += self.const
        e -= ((x * x) @ self.half_inv2)[:, :, None]
        np.exp(e, out=e)
        return np.einsum("mjn,jn->mj", e, self.alpha)
