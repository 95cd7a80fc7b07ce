"""NEUM: a neural energy function with a unique minimum at the goal.

    z(x) = [‖x‖^{1+ε}, ‖x‖^ε xᵀ]ᵀ / s,
    V(x) = wᵀ tanh(A z(x) + b) − wᵀ tanh(b) + α ‖x / S‖²        (z(0) = 0, so V(0) = 0)

Along a ray x = r u, A_i z = r^{1+ε} (A_i0 + A_i,1:·u) / s, which grows with r when
A_i0 > ‖A_i,1:‖; with w_i > 0 and tanh increasing, every unit then raises V along every ray, so V
is positive away from 0, has no other stationary point and, through α > 0, is radially
unbounded. The constraints w_i ≥ δ, A_i0 ≥ δ, A_i0² − ‖A_i,1:‖² ≥ δ hold by construction here:

    w_i = δ + softplus(ω_i),   A_i0 = √(‖A_i,1:‖² + δ) + softplus(κ_i)     (δ ≤ 1)

so an unconstrained L-BFGS in (A_i,1:, κ, b, ω) replaces the paper's trust-constr solve, and a
fitted energy never violates them, not even by a solver tolerance.

The fit makes the energy fall along the demos: minimise mean_k tanh(β cos∠(∇V(x_k), ẋ_k)) + λ‖θ‖²,
θ = (A, b, w) (Jin et al. 2023, second learning approach). Evaluation at query time is numpy.
"""

from __future__ import annotations

import numpy as np
import torch


def _energy_parameters(raw: dict[str, torch.Tensor], delta: float):
    a = raw["a"]
    a0 = torch.sqrt((a * a).sum(dim=1) + delta) + torch.nn.functional.softplus(raw["kappa"])
    A = torch.cat([a0[:, None], a], dim=1)
    w = delta + torch.nn.functional.softplus(raw["omega"])
    return A, raw["b"], w


def _grad_torch(x, A, b, w, eps, s, alpha, S):
    """∇V at the rows of x (none of them 0), differentiable in (A, b, w)."""
    r = torch.linalg.norm(x, dim=1, keepdim=True)
    re = r ** eps
    z = torch.cat([r * re, re * x], dim=1) / s
    g = w * _sech2_torch(z @ A.T + b)
    c0 = g @ A[:, :1]
    c = g @ A[:, 1:]
    cx = (c * x).sum(dim=1, keepdim=True)
    return ((1 + eps) * c0 * re / r * x + re * c + eps * re / r ** 2 * cx * x) / s + 2 * alpha / S ** 2 * x


def _sech2_torch(a):
    e = torch.exp(-2 * a.abs())
    return 4 * e / (1 + e) ** 2


def fit_energy(x: np.ndarray, xd: np.ndarray, *, hidden: int, beta: float, l2: float, eps: float, alpha: float,
               delta: float, s: float, S: float, iters: int, restarts: int, seed: int) -> dict[str, np.ndarray]:
    """Fit (A, b, w) so that ∇V opposes the demo velocities; the best of ``restarts`` seeded starts."""
    keep = (np.linalg.norm(x, axis=1) > 0) & (np.linalg.norm(xd, axis=1) > 0)
    tx = torch.as_tensor(x[keep], dtype=torch.float64)
    txd = torch.as_tensor(xd[keep] / np.linalg.norm(xd[keep], axis=1, keepdims=True), dtype=torch.float64)
    d = x.shape[1]
    gen = torch.Generator().manual_seed(int(seed))
    best = None
    for _ in range(restarts):
        # the paper's start: every parameter uniform in [−0.5, 0.5]
        raw = {k: (torch.rand(shape, generator=gen, dtype=torch.float64) - 0.5).requires_grad_()
               for k, shape in (("a", (hidden, d)), ("kappa", (hidden,)), ("b", (hidden,)), ("omega", (hidden,)))}
        opt = torch.optim.LBFGS(list(raw.values()), lr=1.0, max_iter=iters, max_eval=2 * iters, history_size=20,
                                tolerance_grad=1e-10, tolerance_change=1e-14, line_search_fn="strong_wolfe")

        def objective():
            A, b, w = _energy_parameters(raw, delta)
            gv = _grad_torch(tx, A, b, w, eps, s, alpha, S)
            cos = (gv * txd).sum(dim=1) / torch.linalg.norm(gv, dim=1).clamp_min(1e-300)
            return torch.tanh(beta * cos).mean() + l2 * ((A * A).sum() + (b * b).sum() + (w * w).sum())

        def closure():
            opt.zero_grad()
            loss = objective()
            loss.backward()
            return loss

        opt.step(closure)
        with torch.no_grad():
            loss = float(objective())
            if np.isfinite(loss) and (best is None or loss < best[0]):
                A, b, w = _energy_parameters(raw, delta)
                best = (loss, A.numpy().copy(), b.numpy().copy(), w.numpy().copy())
    if best is None:
        raise FloatingPointError("NEUM training diverged from every start; try another seed")
    return {"A": best[1], "b": best[2], "w": best[3], "loss": np.float64(best[0])}


class Energy:
    """V and ∇V in numpy from fitted (A, b, w) and the fixed scales."""

    def __init__(self, A: np.ndarray, b: np.ndarray, w: np.ndarray, *, eps: float, alpha: float, s: float, S: float):
        self.A, self.b, self.w = A, b, w
        self.eps, self.s = eps, s
        self.quad = alpha / S ** 2
        # z enters only through A z, so 1/s is folded into A
        self.A0 = np.ascontiguousarray(A[:, 0] / s)
        self.Ax = np.ascontiguousarray(A[:, 1:] / s)
        self.tanh_b = np.tanh(b)

    def _hidden(self, x: np.ndarray):
        r = np.sqrt(np.einsum("ij,ij->i", x, x))[:, None]
        re = r ** self.eps
        return r, re, re * (r * self.A0 + x @ self.Ax.T) + self.b

    def value(self, x: np.ndarray) -> np.ndarray:
        _, _, pre = self._hidden(x)
        # the difference first: exactly 0 at the goal, and no cancellation of two O(1) sums near it
        return (np.tanh(pre) - self.tanh_b) @ self.w + self.quad * np.einsum("ij,ij->i", x, x)

    def gradient(self, x: np.ndarray) -> np.ndarray:
        """∇V; 0 at x = 0 (where V, C¹ for ε > 0, has its minimum)."""
        r, re, pre = self._hidden(x)
        e = np.exp(-2.0 * np.abs(pre))
        g = self.w * (4.0 * e / (1.0 + e) ** 2)  # w ⊙ sech²: no overflow, no 1 − tanh² cancellation
        c = g @ self.Ax
        inv_r = np.divide(1.0, r, out=np.zeros_like(r), where=r > 0)
        radial = ((1.0 + self.eps) * (g @ self.A0)[:, None] + self.eps * np.einsum("ij,ij->i", c, x)[:, None] * inv_r)
        return (radial * (re * inv_r) + 2.0 * self.quad) * x + re * c
