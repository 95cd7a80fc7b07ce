"""The torch modules IL2S trains: nominal FCNN, ICNN Lyapunov function, and their projection.

Every module holds ``models`` independent copies of its weights side by side (a leading axis of
every parameter) and evaluates all of them in the same batched products: these networks are so
small that a training step costs the number of tensor operations, not their size, so several
candidate models train for little more than the price of one (``IL2S(candidates=...)``). The
copies share nothing but the input; their losses are summed, so each copy's gradient, and with
Adam (elementwise) each copy's trajectory, is the one it would have alone.

Everything works in the learner's normalised coordinates (states divided by a length scale,
time kept in the data's unit). The ICNN gradient is written out by hand, as in the compiled query
path (``inference.py``), so training differentiates one explicit graph instead of a
double-backward through autograd, and the two paths compute the same expression.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from dsbench_il2s.inference import ANCHORS, RAMP_WIDTH, coupling_masks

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


def _uniform(models: int, *shape: int, bound: float) -> nn.Parameter:
    return nn.Parameter(torch.empty(models, *shape).uniform_(-bound, bound))


class Nominal(nn.Module):
    """f̂(x) = h(x) − h(0) − κ ρ(‖x‖) x with h a tanh FCNN: the goal is an equilibrium of f̂ by construction.

    The tanh units saturate away from the demos, where h tends to a constant drift; the linear
    term (κ ≥ 0, ``damping``) turns that far field into a pull towards the goal. ρ switches it
    on only beyond ``start`` (the demos' reach), so inside, h fits the demos unhindered.
    Layer k of copy m: weights[k][m] (out, in), biases[k][m] (1, out), initialised as nn.Linear.
    """

    def __init__(self, dim: int, widths: tuple[int, ...], models: int = 1, damping: float = 0.0, start: float = 0.0):
        super().__init__()
        sizes = (dim, *widths, dim)
        self.weights = nn.ParameterList(_uniform(models, b, a, bound=1 / math.sqrt(a)) for a, b in zip(sizes[:-1], sizes[1:]))
        self.biases = nn.ParameterList(_uniform(models, 1, b, bound=1 / math.sqrt(a)) for a, b in zip(sizes[:-1], sizes[1:]))
        self.damping = damping
        self.start = start

    def h(self, x: torch.Tensor) -> torch.Tensor:
        """x (models, n, dim) → h (models, n, dim)."""
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, w.transpose(1, 2))
            if k < last:
                x = torch.tanh(x)
        return x

    def forward(self, xa: torch.Tensor) -> torch.Tensor:
        """xa (models, n + 1, dim) with the origin as its last row; returns f̂ (models, n, dim) for the others."""
        h = self.h(xa)
        x = xa[:, :-1]
        if not self.damping:
            return h[:, :-1] - h[:, -1:]
        pull = self.damping * ramp((x * x).sum(-1).sqrt(), self.start)
        return h[:, :-1] - h[:, -1:] - pull[..., None] * x


class ICNN(nn.Module):
    """g(x), convex in x: z₁ = σ(W₀x + b₀), z_{i+1} = σ(U_i z_i + W_i x + b_i), g = u_L z_L + w_L x + b_L.

    Convexity needs U_i ≥ 0 (and σ convex, non-decreasing); ``project()`` clips U after each
    optimiser step. The passthrough weights W_i are stacked in one matrix so every layer's
    x-term comes from a single product. Copy m: W[m] (Σ widths + 1, dim), b[m] (1, Σ widths + 1),
    U[i][m] (widths[i + 1], widths[i]) (the output's u last).
    """

    def __init__(self, dim: int, widths: tuple[int, ...], models: int = 1):
        super().__init__()
        self.widths = tuple(widths)
        outs = (*self.widths, 1)
        bound = 1.0 / math.sqrt(dim)
        self.W = _uniform(models, sum(outs), dim, bound=bound)
        self.b = _uniform(models, 1, sum(outs), bound=bound)
        # non-negative, scaled so a unit of every layer sees a sum of order one
        self.U = nn.ParameterList(nn.Parameter(torch.empty(models, o, i).uniform_(0.0, 1.0 / i))
                                  for i, o in zip(self.widths, outs[1:]))
        self.splits = list(outs)

    @torch.no_grad()
    def project(self) -> None:
        for u in self.U:
            u.clamp_(min=0.0)

    def forward(self, x: torch.Tensor, kind: str, d: float) -> tuple[torch.Tensor, torch.Tensor]:
        """x (n, dim) or (models, n, dim) → g (models, n) and ∇g (models, n, dim), ∇g by reverse accumulation written out."""
        if x.dim() == 2:
            x = x.expand(self.W.shape[0], -1, -1)
        passthrough = torch.split(torch.baddbmm(self.b, x, self.W.transpose(1, 2)), self.splits, dim=2)
        Ws = torch.split(self.W, self.splits, dim=1)
        z, slope = activation(passthrough[0], kind, d)
        slopes = [slope]
        for U, p in zip(self.U[:-1], passthrough[1:-1]):
            z, slope = activation(torch.baddbmm(p, z, U.transpose(1, 2)), kind, d)
            slopes.append(slope)
        u_out = self.U[-1]
        g = torch.baddbmm(passthrough[-1], z, u_out.transpose(1, 2))[..., 0]
        grad = Ws[-1].expand(-1, x.shape[1], -1)
        delta = u_out  # ∂g/∂z_L, broadcast over the rows
        for i in range(len(self.widths) - 1, -1, -1):
            delta = delta * slopes[i]  # ∂g/∂(pre-activation of layer i)
            grad = grad + torch.bmm(delta, Ws[i])
            if i:
                delta = torch.bmm(delta, self.U[i - 1])
        return g, grad


class Warp(nn.Module):
    """φ, the learned coordinates of a warped V (``StableDynamics(warp_layers=...)``), ``models`` copies side by side.

    Each layer is an affine coupling: the coordinates a pass through, the others become
    x_b · exp(s(x_a)) + t(x_a), with s = ``bound`` · tanh(·) and (s, t) from one tanh layer of ``width``
    units. A coupling is a bijection of Rⁿ with a triangular Jacobian of positive diagonal, so φ is a
    diffeomorphism, and with s bounded it is proper. The output layers start at zero: φ starts as the
    identity, and a warped fit starts where a plain one does. Layer l of copy m: W1[l][m] (width, |a|),
    b1[l][m] (1, width), W2[l][m] (2|b|, width; s's rows first), b2[l][m] (1, 2|b|).
    """

    def __init__(self, dim: int, models: int, layers: int, width: int, bound: float):
        super().__init__()
        self.dim, self.bound = dim, float(bound)
        self.masks = coupling_masks(dim, layers)
        # the first layers as nn.Linear would draw them, spread twice as wide (tanh units that start apart)
        self.W1 = nn.ParameterList(_uniform(models, width, len(a), bound=2.0 / math.sqrt(max(1, len(a))))
                                   for a, _ in self.masks)
        self.b1 = nn.ParameterList(_uniform(models, 1, width, bound=1.0) for _ in self.masks)
        self.W2 = nn.ParameterList(nn.Parameter(torch.zeros(models, 2 * len(b), width)) for _, b in self.masks)
        self.b2 = nn.ParameterList(nn.Parameter(torch.zeros(models, 1, 2 * len(b))) for _, b in self.masks)

    def forward(self, x: torch.Tensor, on: torch.Tensor | None = None) -> tuple[torch.Tensor, list]:
        """x (models, n, dim) → y = φ(x) and what ``vjp`` needs (per layer x_b, the hidden units, exp(s), s', W2).
        ``on`` (models, 1, 1), 1 or 0 per copy: a copy with 0 has its output layers zeroed in both passes, so φ
        stays the identity exactly and its warp gets no gradient: it trains as an unwarped model would
        (``StableDynamics(warped=...)``)."""
        saved, y = [], x
        for (a, b), W1, b1, W2, b2 in zip(self.masks, self.W1, self.b1, self.W2, self.b2):
            if on is not None:
                W2, b2 = W2 * on, b2 * on
            xa, xb = y[..., a], y[..., b]
            h = torch.tanh(torch.baddbmm(b1, xa, W1.transpose(1, 2)))
            o = torch.baddbmm(b2, h, W2.transpose(1, 2))
            th = torch.tanh(o[..., : len(b)])
            es = torch.exp(self.bound * th)
            saved.append((xb, h, es, self.bound * (1 - th * th), W2))
            y = self._assemble(a, xa, b, xb * es + o[..., len(b):])
        return y, saved

    def vjp(self, gy: torch.Tensor, saved: list) -> torch.Tensor:
        """J_φᵀ gy: a gradient with respect to y mapped back to x, layer by layer backwards."""
        for ((a, b), W1), (xb, h, es, ds, W2) in zip(reversed(list(zip(self.masks, self.W1))), reversed(saved)):
            gb = gy[..., b]
            q = torch.cat([gb * xb * es * ds, gb], -1)  # with respect to the layer's (s, t)
            ga = gy[..., a] + torch.bmm(torch.bmm(q, W2) * (1 - h * h), W1)
            gy = self._assemble(a, ga, b, gb * es)
        return gy

    def _assemble(self, a, va, b, vb) -> torch.Tensor:
        """The coordinates a from va and b from vb, each in its place."""
        parts = [None] * self.dim
        for i, j in enumerate(a):
            parts[j] = va[..., i]
        for i, j in enumerate(b):
            parts[j] = vb[..., i]
        return torch.stack(parts, -1)


class StableDynamics(nn.Module):
    """f = f̂ − ∇V · ReLU(∇Vᵀf̂ + αV + βε‖x‖²) / ‖∇V‖² with V(x) = σ(g₀(x)) + ε‖x‖², one copy per entry of ``anchors``.

    So V̇ ≤ −αV − βε‖x‖² ≤ −αV: near the goal, where V ≈ ε‖x‖², V decays at rate α + β (β: ``IL2S.beta``).

    g₀ is the ICNN anchored at the goal. ``"value"`` is the paper's g₀ = g(x) − g(0): where g dips
    below g(0) (a convex region around the goal that training does not control), σ(g₀) = 0 and V
    degenerates to ε‖x‖², so the projection forces the distance to the goal down at rate α and a
    demo that first moves away from the goal (LASA's Angle) cannot be followed; no gradient
    reaches g there to undo it. ``"tangent"`` also subtracts the tangent plane,
    g₀ = g(x) − g(0) − ∇g(0)ᵀx: still convex and of the ICNN's form (the linear term joins the
    output passthrough), now with its minimum 0 at the goal, so σ(g₀) > 0 wherever g₀ ≥ d is
    reached and the flat region is gone. Neither is better on every shape (Worm needs "value").

    With ``warp_layers`` > 0, V is built in learned coordinates y = φ(x) (``Warp``, φ(0) = y₀):
    V(x) = σ(g₀(y)) + ε‖y − y₀‖², ∇V(x) = J_φ(x)ᵀ (σ'(g₀) ∇g₀(y) + 2ε(y − y₀)), g anchored at y₀. Its
    sublevel sets are no longer convex, so a demo whose distance to the goal does not fall steadily
    under any convex measure (lasa/NShape, Sine) need not be bent by the projection. V keeps its one
    critical point at the goal (g₀ convex gives ∇g₀(y)ᵀ(y − y₀) ≥ 0, so the bracket is non-zero for
    y ≠ y₀, and J_φ is invertible) and the projection its certificate. ``warped`` (a flag per copy) lets
    warped and unwarped copies train side by side: an unwarped copy's φ stays the identity.
    """

    def __init__(self, dim: int, fcnn_widths, icnn_widths, *, alpha: float, eps: float, d: float, kind: str,
                 damping: float = 0.0, damping_start: float = 0.0, anchors: tuple[str, ...] = ("tangent",),
                 beta: float = 0.0, warp_layers: int = 0, warp_width: int = 16, warp_bound: float = 1.0,
                 warped: tuple[bool, ...] | None = None):
        super().__init__()
        activation(torch.zeros(1), kind, d)  # fail early on an unknown activation
        for anchor in anchors:
            if anchor not in ANCHORS:
                raise ValueError(f"anchor must be one of {ANCHORS}, got {anchor!r}")
        self.anchors = tuple(anchors)
        models = len(self.anchors)
        self.nominal = Nominal(dim, tuple(fcnn_widths), models, damping, damping_start)
        self.icnn = ICNN(dim, tuple(icnn_widths), models)
        self.warp = Warp(dim, models, warp_layers, warp_width, warp_bound) if warp_layers else None
        self.register_buffer("tangent", torch.tensor([[a == "tangent"] for a in self.anchors], dtype=torch.get_default_dtype()))
        # which copies use the warp (None: all of them, and no mask in the step); the others keep φ the identity
        if warped is not None and len(warped) != models:
            raise ValueError(f"warped needs one flag per copy ({models}), got {len(warped)}")
        mixed = self.warp is not None and warped is not None and not all(warped)
        self.warped = tuple(bool(w) for w in warped) if mixed else None
        if self.warped is not None:
            self.register_buffer("warp_on", torch.tensor([[[w]] for w in self.warped], dtype=torch.get_default_dtype()))
        self.alpha, self.eps, self.d, self.kind, self.beta = alpha, eps, d, kind, beta

    @torch.no_grad()
    def keep(self, copies) -> None:
        """Drop every copy but ``copies`` (positions along the copy axis, in order): later products
        evaluate only these. Each parameter keeps its identity (its data is replaced), so an optimiser
        holding it goes on; its per-parameter state must be sliced alike (``IL2S._Training.keep``)."""
        index = torch.as_tensor(list(copies), dtype=torch.long)
        for p in self.parameters():
            p.data = p.data[index].clone()
        self.tangent = self.tangent[index].clone()
        self.anchors = tuple(self.anchors[int(i)] for i in index)
        if self.warped is not None:
            self.warp_on = self.warp_on[index].clone()
            self.warped = tuple(self.warped[int(i)] for i in index)

    def _with_goal(self, x: torch.Tensor) -> torch.Tensor:
        """x (n, dim) → (models, n + 1, dim): every copy sees the rows and the goal after them."""
        return torch.cat([x, x.new_zeros(1, x.shape[1])]).expand(len(self.anchors), -1, -1)

    def lyapunov(self, x: torch.Tensor, xa: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """V (models, n) and ∇V (models, n, dim) at the rows of x; g(0), ∇g(0) from the current weights on every call."""
        xa = self._with_goal(x) if xa is None else xa
        if self.warp is None:
            ya, saved = xa, None
            y = xa[:, :-1]
        else:  # V in the coordinates y = φ(x), measured from the goal's y₀ = φ(0) (the last row)
            ya, saved = self.warp(xa, None if self.warped is None else self.warp_on)
            y = ya[:, :-1] - ya[:, -1:]
        g, grad_g = self.icnn(ya, self.kind, self.d)
        grad0 = self.tangent[..., None] * grad_g[:, -1:]  # ∇g(0) for tangent copies, 0 for value copies
        g0 = g[:, :-1] - g[:, -1:] - (y * grad0).sum(-1)
        s, ds = activation(g0, self.kind, self.d)
        V = s + self.eps * (y * y).sum(-1)
        grad_v = ds[..., None] * (grad_g[:, :-1] - grad0) + 2.0 * self.eps * y
        if saved is None:
            return V, grad_v
        # back to x through J_φᵀ; the goal's row of the warp's record adds nothing
        return V, self.warp.vjp(torch.cat([grad_v, torch.zeros_like(grad_v[:, :1])], 1), saved)[:, :-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """f (models, n, dim) at the rows of x (n, dim)."""
        xa = self._with_goal(x)
        fhat = self.nominal(xa)
        V, grad_v = self.lyapunov(x, xa)
        x = xa[:, :-1]
        violation = torch.relu((grad_v * fhat).sum(-1) + self.alpha * V + self.beta * self.eps * (x * x).sum(-1))
        norm2 = (grad_v * grad_v).sum(-1)
        # ∇V = 0 only at the goal, where f̂ = 0 too: no correction there, and no 0/0 in the graph
        safe = norm2 > 0
        coef = torch.where(safe, violation / torch.where(safe, norm2, torch.ones_like(norm2)), torch.zeros_like(norm2))
        return fhat - coef[..., None] * grad_v
