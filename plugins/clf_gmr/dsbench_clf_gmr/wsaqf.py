"""The weighted sum of asymmetric quadratic functions (WSAQF) and its fit to the demonstrations.

    V(x) = xᵀP⁰x + Σ_l β_l(x) g_l(x)²,   g_l(x) = xᵀP^l(x − μ^l),   β_l = [g_l ≥ 0]

Each P = (1 − η) C Cᵀ / tr(C Cᵀ) + (η / d) I with C lower triangular: every P is symmetric
positive definite by construction, of unit trace, with eigenvalues ≥ η / d, and the fit is
unconstrained. The unit trace removes the scale freedom of ψ (it ignores the size of V), which
otherwise lets the fit shrink P⁰ towards singular and grow the asymmetric terms without bound;
the floor η bounds the eigenvalue ratio. Both keep the level sets free of the knife-edge
valleys near the goal on which explicit Euler chatters instead of converging. (The unit trace is
the equality constraint of the original CLF-DM code, here built into the parameterisation.)

V is C¹ (max(g, 0)² is), V(0) = 0, V ≥ xᵀP⁰x > 0 elsewhere, and
∇V(x)ᵀx = 2xᵀP⁰x + Σ 2β_l g_l (g_l + xᵀP^l x) > 0 for x ≠ 0, so ∇V vanishes only at the goal,
the level sets are star-shaped around it, and ẋ = −c x decreases V for any c > 0.

The fit minimises the objective of Khansari-Zadeh & Billard (2014) over the demo points,
with ψ = ∇Vᵀẋ / (‖∇V‖‖ẋ‖) the cosine between the gradient and the demonstrated velocity:

    J = Σ_{ψ>0} ψ² − w̄ Σ_{ψ<0} ψ²

(the paper's (1+w̄)/2 sign(ψ)ψ² + (1−w̄)/2 ψ²): violations are penalised, and a small bonus w̄
rewards a steeper decrease where V already decreases, which picks among the many V with no
violation one whose gradient lines up with the motion.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import minimize


class WSAQFParams:
    """Unpacking of the flat parameter vector θ = [C⁰, C¹..C^L (lower triangles), μ¹..μ^L]."""

    def __init__(self, d: int, n_asym: int, floor: float):
        self.d, self.n_asym, self.floor = d, n_asym, floor
        self.tril = np.tril_indices(d)
        self.n_tri = len(self.tril[0])

    def pack(self, chol: np.ndarray, mu: np.ndarray) -> np.ndarray:
        """chol: (L + 1, d, d) lower-triangular factors, mu: (L, d) → θ."""
        return np.concatenate([chol[:, self.tril[0], self.tril[1]].ravel(), mu.ravel()])

    def unpack_torch(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """θ → P (L + 1, d, d) symmetric positive definite, μ (L, d)."""
        d, n1 = self.d, self.n_asym + 1
        chol = theta.new_zeros(n1, d, d)
        chol[:, self.tril[0], self.tril[1]] = theta[: n1 * self.n_tri].reshape(n1, self.n_tri)
        S = chol @ chol.transpose(1, 2)
        tr = torch.diagonal(S, dim1=1, dim2=2).sum(1).clamp_min(1e-12)[:, None, None]
        P = (1.0 - self.floor) * S / tr + (self.floor / d) * torch.eye(d, dtype=theta.dtype)
        return P, theta[n1 * self.n_tri :].reshape(self.n_asym, d)

    def unpack(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        P, mu = self.unpack_torch(torch.as_tensor(theta, dtype=torch.float64))
        return P.numpy().copy(), mu.numpy().copy()


def gradient_torch(x: torch.Tensor, P: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
    """∇V at the rows of x (torch, differentiable in P and μ)."""
    grad = 2.0 * x @ P[0]
    for l in range(len(mu)):
        Pl = P[l + 1]
        c = Pl @ mu[l]
        xP = x @ Pl
        g = (xP * x).sum(1) - x @ c
        grad = grad + (2.0 * torch.clamp(g, min=0.0))[:, None] * (2.0 * xP - c)
    return grad


def objective(theta: torch.Tensor, spec: WSAQFParams, x: torch.Tensor, u: torch.Tensor, w_bar: float) -> torch.Tensor:
    """Mean over the points of the ψ objective; u holds the unit demonstrated velocity directions."""
    P, mu = spec.unpack_torch(theta)
    grad = gradient_torch(x, P, mu)
    psi = (grad * u).sum(1) / (grad.norm(dim=1) + 1e-12)
    return torch.where(psi > 0, psi ** 2, -w_bar * psi ** 2).mean()


def fit_wsaqf(x: np.ndarray, xd: np.ndarray, *, n_asym: int, max_iter: int, n_restarts: int,
              w_bar: float, floor: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    """Best of ``n_restarts`` L-BFGS runs on the ψ objective; returns P (L + 1, d, d), μ (L, d), J.

    x are normalised demo states away from the goal, xd their velocities. Every start has
    P⁰ = P^l = I and the μ^l at demo states drawn at random: an asymmetric term opens a valley
    of V from the goal towards its μ, so demo states are where they are useful.
    """
    d = x.shape[1]
    spec = WSAQFParams(d, n_asym, floor)
    xt = torch.as_tensor(x, dtype=torch.float64)
    ut = torch.as_tensor(xd / np.linalg.norm(xd, axis=1, keepdims=True), dtype=torch.float64)

    def fun(theta):
        th = torch.tensor(theta, dtype=torch.float64, requires_grad=True)
        loss = objective(th, spec, xt, ut, w_bar)
        loss.backward()
        return loss.item(), th.grad.numpy().copy()

    chol0 = np.repeat(np.eye(d)[None], n_asym + 1, axis=0)
    best = None
    for _ in range(max(1, n_restarts)):
        mu0 = x[rng.choice(len(x), size=n_asym, replace=len(x) < n_asym)]
        res = minimize(fun, spec.pack(chol0, mu0), jac=True, method="L-BFGS-B",
                       options={"maxiter": max_iter})
        if best is None or res.fun < best.fun:
            best = res
    P, mu = spec.unpack(best.x)
    return P, mu, float(best.fun)


def wsaqf_tables(P: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """G (d² + d + 1, L + 1): φ(x) @ G gives g_1..g_L and then xᵀP⁰x (φ as in gmr.features)."""
    n_asym, d = mu.shape
    G = np.zeros((d * d + d + 1, n_asym + 1))
    for l in range(n_asym):
        G[: d * d, l] = P[l + 1].ravel()
        G[d * d : d * d + d, l] = -P[l + 1] @ mu[l]
    G[: d * d, n_asym] = P[0].ravel()
    return G
