"""The query path: the trained IL2S policy without autograd, in the data's units.

The robot calls ``predict`` on one state at 500 Hz. Through numpy, each array operation costs
about a microsecond whatever its size, and a forward-and-backward pass of two small networks
needs dozens of them; so up to ``BATCH`` states go through one compiled loop (numba), with the
ICNN gradient written out. Larger batches go through the same expression vectorised in numpy,
where BLAS beats the loop (``_batch``); tests hold the two to each other and to autograd.

Per call both paths first evaluate the goal itself, h(0), g(0) and ∇g(0), with the weights they
are given (nothing is cached between calls), then for every state x, in the normalised
coordinates the networks were trained in (x / scale, coordinate by coordinate: ``scale`` holds
one length per coordinate, the same within a unit group, so metres and radians are each divided
by their own; model files before 0.5 hold one number for all):

    f̂(x) = h(x) − h(0) − κ ρ(‖x‖) x
    g₀(x) = g(x) − g(0) − ∇g(0)ᵀx          (anchor "tangent"; "value": g(x) − g(0))
    V(x) = σ(g₀(x)) + ε ‖x‖²,   ∇V = σ'(g₀) ∇g₀ + 2εx
    f(x) = f̂ − ∇V · max(0, ∇Vᵀf̂ + αV) / ‖∇V‖²     (0 at the goal, where ∇V = 0 and f̂ = 0)

and map f back to the data's units. The same expression is what ``networks.py`` trains.
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: width of the ramp of the far-field pull, as a fraction of the radius where it starts
RAMP_WIDTH = 0.25

ANCHORS = ("tangent", "value")

#: from this many states on, predict runs vectorised in numpy (BLAS) instead of the compiled loop
BATCH = 64

# indices into the kernel's parameter vector
_ALPHA, _EPS, _D, _DAMPING, _START, _SMOOTH, _TANGENT = range(7)


# reassociation lets LLVM vectorise the dot products; no assumption about NaN or inf
_JIT = dict(cache=True, fastmath={"reassoc", "contract"})


@numba.njit(**_JIT)
def _tanh(u):
    """tanh through one exp (within 1 ulp of libm's tanh, about 3x faster here)."""
    e = math.exp(-2.0 * abs(u))
    t = (1.0 - e) / (1.0 + e)
    return t if u >= 0.0 else -t


@numba.njit(**_JIT)
def _act(u, d, inv_d, smooth):
    """σ(u), σ'(u): the smooth ReLU of width d (inv_d = 1 / d: no division per unit), or ReLU."""
    if u <= 0.0:
        return 0.0, 0.0
    if not smooth:
        return u, 1.0
    if u < d:
        s = u * inv_d
        return 0.5 * u * s, s
    return u - 0.5 * d, 1.0


def _act_array(u: np.ndarray, d: float, smooth: bool) -> tuple[np.ndarray, np.ndarray]:
    """σ and σ' elementwise on an array (the batch path's ``_act``)."""
    if smooth:
        c = np.clip(u, 0.0, d)
        return c * (u - 0.5 * c) / d, c / d
    return np.maximum(u, 0.0), (u > 0.0).astype(float)


@numba.njit(**_JIT)
def _fcnn(x, fc_w, fc_b, h, a, b):
    """h(x) into ``h``: tanh hidden layers, linear output. a, b: scratch."""
    dim = x.shape[0]
    a[:dim] = x
    n_in = dim
    layers = len(fc_w)
    for k in range(layers):
        W, bias = fc_w[k], fc_b[k]
        for o in range(W.shape[0]):
            acc = bias[o]
            for i in range(n_in):
                acc += W[o, i] * a[i]
            b[o] = _tanh(acc) if k < layers - 1 else acc
        n_in = W.shape[0]
        a[:n_in] = b[:n_in]
    h[:] = a[:dim]


@numba.njit(**_JIT)
def _icnn(x, ic_W, ic_b, ic_U, edges, d, smooth, grad, z, s, delta):
    """∇g(x) into ``grad``; returns g(x). z, s, delta: scratch.

    z₁ = σ(W₀x + b₀), z_{i+1} = σ(U_i z_i + W_i x + b_i), g = u z_L + w x + b, with W and b
    stacked over the layers (layer i: rows edges[i]:edges[i+1], then g's row) and ic_U the U_i
    then u (a tuple, never empty). z, σ' and δ hold every hidden layer side by side likewise.
    """
    dim = x.shape[0]
    inv_d = 1.0 / d
    hidden = len(edges) - 1
    # (each array is taken out of its tuple once per layer: numba counts a reference per access)
    for k in range(hidden):
        lo, hi = edges[k], edges[k + 1]
        for o in range(lo, hi):
            acc = ic_b[o]
            for j in range(dim):
                acc += ic_W[o, j] * x[j]
            z[o] = acc
        if k:
            U = ic_U[k - 1]
            plo = edges[k - 1]
            for o in range(lo, hi):
                acc = z[o]
                for i in range(U.shape[1]):
                    acc += U[o - lo, i] * z[plo + i]
                z[o] = acc
        for o in range(lo, hi):
            z[o], s[o] = _act(z[o], d, inv_d, smooth)
    top = edges[hidden]
    u = ic_U[hidden - 1]
    plo = edges[hidden - 1]
    g = ic_b[top]
    for j in range(dim):
        g += ic_W[top, j] * x[j]
    for i in range(u.shape[1]):
        g += u[0, i] * z[plo + i]
    # backward: δ_i = ∂g/∂(pre-activations of layer i); ∇g = w + Σ_i W_iᵀ δ_i
    for i in range(u.shape[1]):
        delta[plo + i] = u[0, i] * s[plo + i]
    for k in range(hidden - 1, 0, -1):  # δ_{k−1} = (U_kᵀ δ_k) ∘ σ'_{k−1}, row by row of U (contiguous)
        U = ic_U[k - 1]
        lo, hi, plo = edges[k], edges[k + 1], edges[k - 1]
        width = U.shape[1]
        for i in range(width):
            delta[plo + i] = 0.0
        for o in range(lo, hi):
            dl = delta[o]
            for i in range(width):
                delta[plo + i] += U[o - lo, i] * dl
        for i in range(plo, plo + width):
            delta[i] *= s[i]
    for j in range(dim):
        acc = ic_W[top, j]
        for o in range(top):
            acc += ic_W[o, j] * delta[o]
        grad[j] = acc
    return g


@numba.njit(**_JIT)
def _evaluate(x, scale, fc_w, fc_b, ic_W, ic_b, ic_U, edges, p, f, fhat, V, grad_v, corr):
    """f, f̂, V, ∇V and the correction term f̂ − f at the rows of x (data units in and out; scale (dim,))."""
    n, dim = x.shape
    alpha, eps, d, damping, start = p[_ALPHA], p[_EPS], p[_D], p[_DAMPING], p[_START]
    smooth, tangent = p[_SMOOTH] > 0.0, p[_TANGENT] > 0.0
    width = dim
    for W in fc_w:
        width = max(width, W.shape[0])
    a, b = np.empty(width), np.empty(width)
    z, s, delta = np.empty(edges[-1]), np.empty(edges[-1]), np.empty(edges[-1])
    h0, grad0, h, grad, xn = np.empty(dim), np.empty(dim), np.empty(dim), np.empty(dim), np.empty(dim)
    # the goal's own terms, from the weights as they are now
    zero = np.zeros(dim)
    _fcnn(zero, fc_w, fc_b, h0, a, b)
    g0 = _icnn(zero, ic_W, ic_b, ic_U, edges, d, smooth, grad0, z, s, delta)
    if not tangent:
        grad0[:] = 0.0
    for r in range(n):
        nx = 0.0
        at_goal = True
        for j in range(dim):
            xn[j] = x[r, j] / scale[j]
            nx += xn[j] * xn[j]
            at_goal = at_goal and x[r, j] == 0.0
        _fcnn(xn, fc_w, fc_b, h, a, b)
        g = _icnn(xn, ic_W, ic_b, ic_U, edges, d, smooth, grad, z, s, delta)
        kappa = damping
        if damping != 0.0 and start > 0.0:
            t = min(max((math.sqrt(nx) - start) / (RAMP_WIDTH * start), 0.0), 1.0)
            kappa = damping * t * t * (3.0 - 2.0 * t)
        u = g - g0
        for j in range(dim):
            u -= grad0[j] * xn[j]
        sig, dsig = _act(u, d, 1.0 / d, smooth)
        v = sig + eps * nx
        dot = norm2 = 0.0
        for j in range(dim):
            fj = h[j] - h0[j] - kappa * xn[j]
            gj = dsig * (grad[j] - grad0[j]) + 2.0 * eps * xn[j]
            fhat[r, j] = fj
            grad_v[r, j] = gj
            dot += gj * fj
            norm2 += gj * gj
        # ∇V vanishes only at the goal, where f̂ = 0 as well: no correction there, and no 0/0
        c = max(dot + alpha * v, 0.0) / norm2 if norm2 > 0.0 else 0.0
        for j in range(dim):
            f[r, j] = 0.0 if at_goal else (fhat[r, j] - c * grad_v[r, j]) * scale[j]
            corr[r, j] = c * grad_v[r, j] * scale[j]
            fhat[r, j] *= scale[j]
            grad_v[r, j] /= scale[j]
        V[r] = v
    return f


class QueryPath:
    """f, f̂, V and ∇V of a trained model; ``state`` as in ``IL2S.state_dict`` (normalised units)."""

    def __init__(self, state: dict[str, np.ndarray], *, alpha: float, eps: float, d: float, kind: str,
                 damping: float = 0.0, anchor: str = "tangent"):
        if anchor not in ANCHORS:
            raise ValueError(f"anchor must be one of {ANCHORS}, got {anchor!r}")
        layers = int(state["fc_layers"])
        # tuples, not lists: numba unboxes a tuple of arrays in well under a microsecond per call
        self.fc_w = tuple(np.ascontiguousarray(state[f"fc{i}_w"], dtype=float) for i in range(layers))
        self.fc_b = tuple(np.ascontiguousarray(state[f"fc{i}_b"], dtype=float) for i in range(layers))
        widths = [int(w) for w in state["icnn_widths"]]
        self.ic_W = np.ascontiguousarray(state["icnn_W"], dtype=float)  # (Σ widths + 1, dim)
        self.ic_b = np.ascontiguousarray(state["icnn_b"], dtype=float)
        # U₁ … U_{L−1} and the output's (1, last width) u
        self.ic_U = tuple(np.ascontiguousarray(state[f"icnn_U{i}"], dtype=float) for i in range(len(widths)))
        self.edges = np.concatenate([[0], np.cumsum(widths)]).astype(np.int64)  # layer i: units edges[i]:edges[i+1]
        self.dim = self.ic_W.shape[1]
        # one length per coordinate (0.5); files before 0.5 hold one for all, which broadcasts
        self.scale = np.ascontiguousarray(np.broadcast_to(np.asarray(state["scale"], dtype=float), (self.dim,)))
        start = float(state["damping_start"]) if "damping_start" in state else 0.0
        self.params = np.array([alpha, eps, d, damping, start, kind == "smooth_relu", anchor == "tangent"], float)
        self.smooth = kind == "smooth_relu"

    def _run(self, x: np.ndarray):
        x = np.ascontiguousarray(x)
        if len(x) >= BATCH:
            return self._batch(x)
        n = len(x)
        f, fhat, grad_v = np.empty((n, self.dim)), np.empty((n, self.dim)), np.empty((n, self.dim))
        V, corr = np.empty(n), np.empty((n, self.dim))
        _evaluate(x, self.scale, self.fc_w, self.fc_b, self.ic_W, self.ic_b, self.ic_U, self.edges,
                  self.params, f, fhat, V, grad_v, corr)
        return f, fhat, V, grad_v, corr

    def _batch(self, x: np.ndarray):
        """The kernel's expression vectorised over rows (numpy, BLAS), the goal as the last row."""
        alpha, eps, d, damping, start = self.params[:5]
        X = np.zeros((len(x) + 1, self.dim))
        np.divide(x, self.scale, out=X[:-1])
        h = X
        for k, (w, b) in enumerate(zip(self.fc_w, self.fc_b)):
            h = h @ w.T + b
            if k < len(self.fc_w) - 1:
                np.tanh(h, out=h)
        P = X @ self.ic_W.T + self.ic_b
        e = self.edges
        slopes, z = [], None
        for k in range(len(e) - 1):
            u = P[:, e[k]:e[k + 1]] if k == 0 else P[:, e[k]:e[k + 1]] + z @ self.ic_U[k - 1].T
            z, slope = _act_array(u, d, self.smooth)
            slopes.append(slope)
        g = z @ self.ic_U[-1][0] + P[:, e[-1]]
        delta = slopes[-1] * self.ic_U[-1][0]
        grad = delta @ self.ic_W[e[-2]:e[-1]] + self.ic_W[e[-1]]
        for k in range(len(e) - 2, 0, -1):
            delta = (delta @ self.ic_U[k - 1]) * slopes[k - 1]
            grad += delta @ self.ic_W[e[k - 1]:e[k]]
        Xn, n = X[:-1], len(x)
        nx = np.einsum("ij,ij->i", Xn, Xn)
        kappa = np.full(n, damping)
        if damping and start > 0:
            t = np.clip((np.sqrt(nx) - start) / (RAMP_WIDTH * start), 0.0, 1.0)
            kappa = damping * t * t * (3.0 - 2.0 * t)
        grad0 = grad[-1] if self.params[_TANGENT] else np.zeros(self.dim)
        u = g[:-1] - g[-1] - Xn @ grad0
        sig, dsig = _act_array(u, d, self.smooth)
        V = sig + eps * nx
        fhat = h[:-1] - h[-1] - kappa[:, None] * Xn
        grad_v = dsig[:, None] * (grad[:-1] - grad0) + 2.0 * eps * Xn
        norm2 = np.einsum("ij,ij->i", grad_v, grad_v)
        viol = np.maximum(np.einsum("ij,ij->i", grad_v, fhat) + alpha * V, 0.0)
        c = np.divide(viol, norm2, out=np.zeros(n), where=norm2 > 0.0)
        f = (fhat - c[:, None] * grad_v) * self.scale
        f[~x.any(axis=1)] = 0.0  # the goal stays an exact equilibrium whatever BLAS rounds
        return f, fhat * self.scale, V, grad_v / self.scale, c[:, None] * grad_v * self.scale

    def predict(self, x: np.ndarray) -> np.ndarray:
        return self._run(x)[0]

    def parts(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """f̂, V, ∇V, the correction term (what the projection subtracts from f̂) and f at the rows of x (data units)."""
        f, fhat, V, grad_v, corr = self._run(x)
        return {"nominal": fhat, "V": V, "grad_V": grad_v, "correction": corr, "f": f}

    def lyapunov(self, x: np.ndarray) -> np.ndarray:
        return self.parts(x)["V"]
