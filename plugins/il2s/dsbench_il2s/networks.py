"""The torch modules IL2S trains: nominal FCNN, ICNN Lyapunov function, and their projection.

Everything works in the learner's normalised coordinates (states divided by a length scale,
time kept in the data's unit). The ICNN gradient is written out by hand, as in the compiled query
path (``inference.py``), so training differentiates one explicit graph instead of a
double-backward through autograd, and the two paths compute the same expression.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from dsbench_il2s.inference import ANCHORS, RAMP_WIDTH

ACTIVATIONS = ("smooth_relu", "relu")


def activation(z: torch.Tensor, kind: str, d: float) -> tuple[torch.Tensor, torch.Tensor]:
    """σ(z) and σ'(z) for the ICNN and the outer σ of V.

    smooth_relu: 0 for z ≤ 0, z²/(2d) on (0, d), z − d/2 beyond; with c = clip(z, 0, d) that is
    c (z − c/2) / d, and σ' = c / d, continuous at 0 and d. relu is the paper's ablation: its
    derivative jumps at 0, so ∇V, and with it the projected f, is discontinuous.
    """
    if kind == "smooth_relu":
        c = z.clamp(0.0, d)
        return c * (z - 0.5 * c) / d, c / d
    if kind == "relu":
        return z.clamp_min(0.0), (z > 0).to(z.dtype)
    raise ValueError(f"activation must be one of {ACTIVATIONS}, got {kind!r}")


def ramp(r: torch.Tensor, start: float) -> torch.Tensor:
    """ρ(r): 0 up to ``start``, a C¹ smoothstep up to 1.25 ``start``, 1 beyond (1 everywhere if start = 0)."""
    if start <= 0.0:
        return torch.ones_like(r)
    t = ((r - start) / (RAMP_WIDTH * start)).clamp(0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


class Nominal(nn.Module):
    """f̂(x) = h(x) − h(0) − κ ρ(‖x‖) x with h a tanh FCNN: the goal is an equilibrium of f̂ by construction.

    The tanh units saturate away from the demos, where h tends to a constant drift; the linear
    term (κ ≥ 0, ``damping``) turns that far field into a pull towards the goal. ρ switches it
    on only beyond ``start`` (the demos' reach), so inside, h fits the demos unhindered.
    """

    def __init__(self, dim: int, widths: tuple[int, ...], damping: float = 0.0, start: float = 0.0):
        super().__init__()
        sizes = (dim, *widths, dim)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))
        self.damping = damping
        self.start = start

    def h(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers[:-1]:
            x = torch.tanh(layer(x))
        return self.layers[-1](x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x has the origin appended as its last row; returns f̂ for the other rows."""
        h = self.h(x)
        x = x[:-1]
        if not self.damping:
            return h[:-1] - h[-1:]
        pull = self.damping * ramp((x * x).sum(1).sqrt(), self.start)
        return h[:-1] - h[-1:] - pull[:, None] * x


class ICNN(nn.Module):
    """g(x), convex in x: z₁ = σ(W₀x + b₀), z_{i+1} = σ(U_i z_i + W_i x + b_i), g = u_L z_L + w_L x + b_L.

    Convexity needs U_i ≥ 0 (and σ convex, non-decreasing); ``project()`` clips U after each
    optimiser step. The passthrough weights W_i are stacked in one matrix so every layer's
    x-term comes from a single product.
    """

    def __init__(self, dim: int, widths: tuple[int, ...]):
        super().__init__()
        self.widths = tuple(widths)
        outs = (*self.widths, 1)
        self.W = nn.Parameter(torch.empty(sum(outs), dim))
        self.b = nn.Parameter(torch.empty(sum(outs)))
        self.U = nn.ParameterList(nn.Parameter(torch.empty(o, i)) for i, o in zip(self.widths, outs[1:]))
        self.splits = list(outs)
        self.reset_parameters(dim)

    def reset_parameters(self, dim: int) -> None:
        bound = 1.0 / math.sqrt(dim)
        nn.init.uniform_(self.W, -bound, bound)
        nn.init.uniform_(self.b, -bound, bound)
        for u in self.U:
            # non-negative, scaled so a unit of every layer sees a sum of order one
            nn.init.uniform_(u, 0.0, 1.0 / u.shape[1])

    @torch.no_grad()
    def project(self) -> None:
        for u in self.U:
            u.clamp_(min=0.0)

    def forward(self, x: torch.Tensor, kind: str, d: float) -> tuple[torch.Tensor, torch.Tensor]:
        """g (n,) and ∇g (n, dim), with ∇g by reverse accumulation written out."""
        passthrough = torch.split(x @ self.W.T + self.b, self.splits, dim=1)
        Ws = torch.split(self.W, self.splits, dim=0)
        z, slope = activation(passthrough[0], kind, d)
        slopes = [slope]
        for U, p in zip(self.U[:-1], passthrough[1:-1]):
            z, slope = activation(z @ U.T + p, kind, d)
            slopes.append(slope)
        u_out = self.U[-1]
        g = (z @ u_out.T + passthrough[-1])[:, 0]
        grad = Ws[-1].expand(len(x), -1)
        delta = u_out  # ∂g/∂z_L
        for i in range(len(self.widths) - 1, -1, -1):
            delta = delta * slopes[i]  # ∂g/∂(pre-activation of layer i)
            grad = grad + delta @ Ws[i]
            if i:
                delta = delta @ self.U[i - 1]
        return g, grad


class StableDynamics(nn.Module):
    """f = f̂ − ∇V · ReLU(∇Vᵀf̂ + αV) / ‖∇V‖² with V(x) = σ(g₀(x)) + ε‖x‖².

    g₀ is the ICNN anchored at the goal. ``anchor="value"`` is the paper's g₀ = g(x) − g(0): where
    g dips below g(0) (a convex region around the goal that training does not control), σ(g₀) = 0
    and V degenerates to ε‖x‖², so the projection forces the distance to the goal down at rate α
    and a demo that first moves away from the goal (LASA's Angle) cannot be followed; no
    gradient reaches g there to undo it. ``"tangent"`` (the default) also subtracts the tangent
    plane, g₀ = g(x) − g(0) − ∇g(0)ᵀx: still convex and of the ICNN's form (the linear term
    joins the output passthrough), now with its minimum 0 at the goal, so σ(g₀) > 0 wherever
    g₀ ≥ d is reached and the flat region is gone.
    """

    def __init__(self, dim: int, fcnn_widths, icnn_widths, *, alpha: float, eps: float, d: float, kind: str,
                 damping: float = 0.0, damping_start: float = 0.0, anchor: str = "tangent"):
        super().__init__()
        activation(torch.zeros(1), kind, d)  # fail early on an unknown activation
        if anchor not in ANCHORS:
            raise ValueError(f"anchor must be one of {ANCHORS}, got {anchor!r}")
        self.nominal = Nominal(dim, tuple(fcnn_widths), damping, damping_start)
        self.icnn = ICNN(dim, tuple(icnn_widths))
        self.alpha, self.eps, self.d, self.kind, self.anchor = alpha, eps, d, kind, anchor

    def lyapunov(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """V and ∇V at the rows of x; g(0) and ∇g(0) are evaluated with the current weights on every call."""
        xa = torch.cat([x, x.new_zeros(1, x.shape[1])])
        g, grad_g = self.icnn(xa, self.kind, self.d)
        g0, grad_g0 = g[:-1] - g[-1], grad_g[:-1]
        if self.anchor == "tangent":
            g0 = g0 - x @ grad_g[-1]
            grad_g0 = grad_g0 - grad_g[-1]
        s, ds = activation(g0, self.kind, self.d)
        V = s + self.eps * (x * x).sum(1)
        return V, ds[:, None] * grad_g0 + 2.0 * self.eps * x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        xa = torch.cat([x, x.new_zeros(1, x.shape[1])])
        fhat = self.nominal(xa)
        V, grad_v = self.lyapunov(x)
        violation = torch.relu((grad_v * fhat).sum(1) + self.alpha * V)
        norm2 = (grad_v * grad_v).sum(1)
        # ∇V = 0 only at the goal, where f̂ = 0 too: no correction there, and no 0/0 in the graph
        safe = norm2 > 0
        coef = torch.where(safe, violation / torch.where(safe, norm2, torch.ones_like(norm2)), torch.zeros_like(norm2))
        return fhat - coef[:, None] * grad_v
