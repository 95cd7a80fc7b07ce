"""GP regression of the demo velocities: one independent output per dimension.

The hyperparameters (RBF-ARD lengthscales, output scale, noise; one set per output) maximise the
exact marginal likelihood in gpytorch. The goal enters as a noise-free zero-velocity training
point, in the likelihood too (:class:`_GoalNoiseFree`). Once the hyperparameters are known, the
solve α = (K + Σ)⁻¹ y is done once in float64 (:func:`solve`), and :func:`sparse_mean` puts the
same posterior mean on a greedy subset of the training inputs, as close to it as asked.
:class:`PosteriorMean` answers queries in numpy: one kernel vector per output and a dot product,
no torch at query time.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
from scipy.linalg import cho_factor, cho_solve, solve_triangular
from scipy.spatial.distance import cdist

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
    return outputscale * np.exp(-0.5 * cdist(xa / lengthscale, xb / lengthscale, "sqeuclidean"))


def solve(x: np.ndarray, y: np.ndarray, noisy: np.ndarray, hyper: dict[str, np.ndarray]) -> np.ndarray:
    """α (D, n) = (K_j + Σ_j)⁻¹ y_j per output, with the likelihood's noise (none at the goal)."""
    alpha = np.empty((y.shape[1], len(x)))
    for j in range(y.shape[1]):
        K = rbf(x, x, hyper["lengthscale"][j], hyper["outputscale"][j])
        K[np.diag_indices_from(K)] += hyper["noise"][j] * noisy + _JITTER
        alpha[j] = cho_solve(cho_factor(K, lower=True), y[:, j])
    return alpha


def _noise(noisy: np.ndarray, hyper: dict[str, np.ndarray], j: int) -> np.ndarray:
    return hyper["noise"][j] * noisy + _JITTER


def sparse_mean(x: np.ndarray, y: np.ndarray, noisy: np.ndarray, hyper: dict[str, np.ndarray], check: np.ndarray,
                exact: np.ndarray, *, tol: float, step: int = 10) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per output j, inducing points Z_j ⊂ x (indices) and weights w_j with m_j(q) = k_j(q, Z_j) w_j.

    Z_j is a prefix of the greedy pivoted-Cholesky order of K_j: the goal (the last row of x)
    first, then each time the training input whose prior variance the points chosen so far leave
    most unexplained, diag(K − K_xZ K_ZZ⁻¹ K_Zx). w_j is the subset-of-regressors (DTC, and
    Titsias' variational) posterior mean from all the training points and their noise: the GP
    restricted to the span of k_j(·, Z_j), fitted to every y. The prefix grows by ``step`` points
    until max |m_j − exact_j| ≤ tol on the ``check`` states (``exact``: the exact posterior mean
    there), or until the residual variance is at rounding level (then it is the exact GP).

    In the factor's coordinates Φ = K_xZ L⁻ᵀ (K_ZZ = L Lᵀ, both read off the pivoted Cholesky)
    this is Bayesian linear regression with prior N(0, I): v = (ΦᵀΛ⁻¹Φ + I)⁻¹ΦᵀΛ⁻¹y, w = L⁻ᵀv.
    The Gram matrix ΦᵀΛ⁻¹Φ grows by one row per point, so the search costs one O(n m²) pass.
    """
    n = len(x)
    out = []
    for j in range(y.shape[1]):
        ell, s = hyper["lengthscale"][j], hyper["outputscale"][j]
        K = rbf(x, x, ell, s)
        inv_sd = 1.0 / np.sqrt(_noise(noisy, hyper, j))
        ys = y[:, j] * inv_sd
        diag = np.full(n, s)  # the residual prior variance at every training input
        F = np.zeros((n, n))  # row k: column k of the pivoted Cholesky factor of K
        Fs = np.zeros((n, n))  # ... times Λ^{-1/2}: row k is column k of Λ^{-1/2}Φ
        A = np.zeros((n, n))  # ΦᵀΛ⁻¹Φ + I, leading block
        b = np.zeros(n)  # ΦᵀΛ⁻¹y
        kc = np.empty((len(check), n))  # column k: the check states against the k-th point chosen
        piv = np.empty(n, dtype=int)
        i, cols = n - 1, 0
        for k in range(n):
            piv[k] = i
            F[k] = (K[i] - F[:k, i] @ F[:k]) / np.sqrt(diag[i])
            Fs[k] = F[k] * inv_sd
            A[k, : k + 1] = A[: k + 1, k] = Fs[: k + 1] @ Fs[k]
            A[k, k] += 1.0
            b[k] = Fs[k] @ ys
            diag -= F[k] ** 2
            diag[i] = 0.0
            np.maximum(diag, 0.0, out=diag)
            done = k + 1 == n or diag.max() <= 1e-12 * s
            if done or (k + 1) % step == 0:
                m = k + 1
                v = cho_solve(cho_factor(A[:m, :m], lower=True), b[:m])
                w = solve_triangular(F[:m, piv[:m]].T, v, trans="T", lower=True)  # L = F[:, Z]ᵀ
                kc[:, cols:m] = rbf(check, x[piv[cols:m]], ell, s)
                cols = m
                if done or np.max(np.abs(kc[:, :m] @ w - exact[:, j])) <= tol:
                    out.append((piv[:m].copy(), w))
                    break
            i = int(np.argmax(diag))
    return out


class PosteriorMean:
    """m_j(x) = s_j Σ_{k ∈ S_j} exp(−½‖(x − X_k)/ℓ_j‖²) α_k for all outputs j.

    ``x`` (N, d) holds the kernel points of every output, those of output j in the j-th block of
    ``sizes`` (N = Σ sizes), ``alpha`` (N,) their weights; an exact GP passes ``alpha`` as (D, n)
    and one shared ``x`` (n, d). The points are stored divided by their output's lengthscales, so
    a query is, per output, one scaled squared distance (scipy's cdist: the differences
    themselves, no cancellation of expanded squares), one exp and one dot product.
    """

    _CHUNK = 4_000_000  # elements of the (m, N) kernel block per step: ~32 MB

    def __init__(self, x: np.ndarray, alpha: np.ndarray, lengthscale: np.ndarray, outputscale: np.ndarray,
                 sizes: np.ndarray | None = None):
        D = len(outputscale)
        if alpha.ndim == 2:  # exact GP: every output on the same points
            sizes = np.full(D, len(x))
            x, alpha = np.tile(x, (D, 1)), alpha.ravel()
        self.sizes = np.asarray(sizes, dtype=int)
        self.owner = np.repeat(np.arange(D), self.sizes)
        self.inv_l = np.ascontiguousarray(1.0 / lengthscale)  # (D, d)
        self.points = np.ascontiguousarray(x * self.inv_l[self.owner])  # (N, d): X_k / ℓ_j
        self.alpha = np.ascontiguousarray(alpha, dtype=float)
        self.outputscale = np.asarray(outputscale, dtype=float)
        ends = np.cumsum(self.sizes)
        self.blocks = [slice(a, b) for a, b in zip(np.r_[0, ends[:-1]], ends)]
        self.D, self.n = D, len(x)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        m = len(x)
        step = max(1, self._CHUNK // self.n)
        if m <= step:
            return self._block(x)
        return np.concatenate([self._block(x[i : i + step]) for i in range(0, m, step)])

    def _block(self, x: np.ndarray) -> np.ndarray:
        out = np.empty((len(x), self.D))
        for j, sl in enumerate(self.blocks):
            k = np.exp(-0.5 * cdist(x * self.inv_l[j], self.points[sl], "sqeuclidean"))
            out[:, j] = self.outputscale[j] * (k @ self.alpha[sl])
        return out
