"""The query path: the trained IL2S policy without autograd, in the data's units.

The robot calls ``predict`` on one state at 500 Hz. Through numpy, each array operation costs
about a microsecond whatever its size, and a forward-and-backward pass of two small networks
needs dozens of them; so up to ``BATCH`` states go through one compiled loop (numba), with the
ICNN gradient written out. Larger batches go through the same expression vectorised in numpy,
where BLAS beats the loop (``_batch``); tests hold the two to each other and to autograd.

The goal's own terms h(0), g(0) and ∇g(0) depend on the final weights alone: ``QueryPath``
computes them once, when a model is fitted or loaded (training evaluates them with the current
weights at every step, ``networks.py``). Then, for every state x, in the normalised
coordinates the networks were trained in (x / scale, coordinate by coordinate: ``scale`` holds
one length per coordinate, the same within a unit group, so metres and radians are each divided
by their own; model files before 0.5 hold one number for all):

    f̂(x) = h(x) − h(0) − κ ρ(‖x‖) x
    g₀(x) = g(x) − g(0) − ∇g(0)ᵀx          (anchor "tangent"; "value": g(x) − g(0))
    V(x) = σ(g₀(x)) + ε ‖x‖²,   ∇V = σ'(g₀) ∇g₀ + 2εx
    f(x) = f̂ − ∇V · max(0, ∇Vᵀf̂ + αV + βε‖x‖²) / ‖∇V‖²   (0 at the goal, where ∇V = 0 and f̂ = 0)

and map f back to the data's units. The same expression is what ``networks.py`` trains. A warped model
(``IL2S(warp_layers=...)``) builds V in the coordinates y = φ(x) of its coupling layers instead, with
y₀ = φ(0) among the goal's terms: g₀ = g(y) − g(y₀) − ∇g(y₀)ᵀ(y − y₀), V = σ(g₀) + ε‖y − y₀‖² and
∇V = J_φᵀ(σ'(g₀)∇g₀ + 2ε(y − y₀)), J_φᵀ applied layer by layer backwards (``_warp_vjp``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: width of the ramp of the far-field pull, as a fraction of the radius where it starts
RAMP_WIDTH = 0.25

ANCHORS = ("tangent", "value")

#: a coupling layer's weights in a model state, as ``warp{layer}_{name}`` (``networks.Warp``)
WARP_WEIGHTS = ("W1", "b1", "W2", "b2")

#: from this many states on, predict runs vectorised in numpy (BLAS) instead of the compiled loop
BATCH = 64

# indices into the kernel's parameter vector (_BOUND: the warp's bound on its log-scales)
_ALPHA, _EPS, _D, _DAMPING, _START, _SMOOTH, _TANGENT, _BETA, _BOUND = range(9)
# indices into a packed model's layout (``_pack``): the state's dimension, the FCNN's and the ICNN's
# layer counts, where their weights start in theta, the widest FCNN layer, Σ ICNN widths, the warp's
# layer count (0: no warp) and width, where its per-layer records start in the layout; then the FCNN's and
# the ICNN's widths, then per coupling layer: where its weights start in theta, |a|, |b|, a, b
_DIM, _NFC, _NIC, _FC, _IC, _WIDE, _TOTAL, _NWARP, _WWIDTH, _WLAYERS, _WIDTHS = range(11)
# where a packed theta holds the parameter vector, the goal's terms (h(0), ∇g(y₀), g(y₀), y₀) and the scale
_NPARAMS = 9
_GOAL = _NPARAMS


# reassociation lets LLVM vectorise the dot products; no assumption about NaN or inf
_JIT = dict(cache=True, fastmath={"reassoc", "contract"}, error_model="numpy")


# tanh through a hand-written exp (Cody-Waite reduction by ln 2, a degree-13 polynomial for e^r − 1, 2^k
# from its exponent bits) so that a layer's units go through the vector unit together: a call of libm's exp
# per unit cannot be vectorised, and was half of a single-state query. Within 3 ulp of libm's tanh (tested),
# also near 0, where (1 − e^{−2|u|}) / (1 + e^{−2|u|}) loses digits.
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10  # k ln2_hi exact for |k| < 2^20
_INV_LN2 = 1.44269504088896338700e+00
_ROUND = 6755399441055744.0  # 1.5 · 2^52: adding it rounds to an integer, held in the low mantissa bits
_EXPM1 = tuple(1.0 / math.factorial(n) for n in range(13, 1, -1))  # 1/13! … 1/2!, for Horner
_SATURATE = 40.0  # tanh(20) rounds to 1: e^{−40} needs no larger exponents


@numba.njit(cache=True, fastmath={"contract"}, error_model="numpy")
def _tanh_layer(u, out, n):
    """out[:n] = tanh(u[:n]); out is also the scratch of 2^k (no ``reassoc``: it would fold the rounding
    constant away; ``error_model="numpy"``: Python's check of every division for 0 stops LLVM vectorising)."""
    bits = out[:n].view(np.int64)
    for o in range(n):
        out[o] = -min(2.0 * abs(u[o]), _SATURATE) * _INV_LN2 + _ROUND  # k = round(−2|u| / ln 2) + _ROUND
    for o in range(n):
        bits[o] = (bits[o] + 1023) << 52  # k's low bits into the exponent field: 2^k (k in [−58, 0])
    for o in range(n):
        x = -min(2.0 * abs(u[o]), _SATURATE)
        k = (x * _INV_LN2 + _ROUND) - _ROUND
        r = (x - k * _LN2_HI) - k * _LN2_LO  # |r| <= ln2 / 2
        p = _EXPM1[0]
        for c in _EXPM1[1:]:
            p = p * r + c
        scale = out[o]
        em1 = scale * (p * r * r + r) + (scale - 1.0)  # e^x − 1 = 2^k (e^r − 1) + 2^k − 1
        out[o] = math.copysign(-em1 / (2.0 + em1), u[o])


@numba.njit(**_JIT)
def _act(u, d, inv_d, smooth):
    """σ(u), σ'(u): the smooth ReLU of width d (inv_d = 1 / d: no division per unit), or ReLU."""
    # selects, not branches: a layer's units go through the vector unit together
    linear = (not smooth) or u >= d
    s = 1.0 if linear else u * inv_d
    sig = (u - 0.5 * d if smooth else u) if linear else 0.5 * u * s
    return (sig if u > 0.0 else 0.0), (s if u > 0.0 else 0.0)


def coupling_masks(dim: int, layers: int) -> list[tuple[list[int], list[int]]]:
    """Per coupling layer of a warp (a, b): the coordinates it passes through and those it transforms,
    alternating (coordinate j passes layer l when j + l is even); in one dimension each layer transforms it
    by constants."""
    masks = []
    for layer in range(layers):
        a = [j for j in range(dim) if (j + layer) % 2 == 0]
        b = [j for j in range(dim) if (j + layer) % 2 == 1]
        masks.append(([], a) if not b else (a, b))
    return masks


def _act_array(u: np.ndarray, d: float, smooth: bool) -> tuple[np.ndarray, np.ndarray]:
    """σ and σ' elementwise on an array (the batch path's ``_act``)."""
    if smooth:
        c = np.clip(u, 0.0, d)
        return c * (u - 0.5 * c) / d, c / d
    return np.maximum(u, 0.0), (u > 0.0).astype(float)


@numba.njit(**_JIT)
def _fcnn(xn, theta, layout, a, b, h):
    """h(xn) into ``h``: tanh hidden layers, linear output; a, b: scratch of the widest layer.

    Layer k's weights then biases lie flat in ``theta`` from offset FC, each layer taken as one 2-D view
    (a view per row would cost a reference count each): a hidden layer's transposed (in, out), so that
    b += W[i] a[i] runs over its units in the vector unit, with no sum across a vector; the output
    layer's (out, in), a few dot products over the last hidden layer.
    """
    dim, layers = layout[_DIM], layout[_NFC]
    for j in range(dim):
        a[j] = xn[j]
    pos, n_in = layout[_FC], dim
    for k in range(layers - 1):
        n_out = layout[_WIDTHS + k]
        W = theta[pos: pos + n_in * n_out].reshape((n_in, n_out))
        bias = theta[pos + n_in * n_out: pos + n_in * n_out + n_out]
        for o in range(n_out):
            b[o] = bias[o]
        for i in range(n_in):
            ai = a[i]
            for o in range(n_out):
                b[o] += W[i, o] * ai
        _tanh_layer(b, a, n_out)  # a is read no more: the next layer's input
        pos += n_in * n_out + n_out
        n_in = n_out
    n_out = layout[_WIDTHS + layers - 1]
    W = theta[pos: pos + n_out * n_in].reshape((n_out, n_in))
    bias = theta[pos + n_out * n_in: pos + n_out * n_in + n_out]
    for o in range(n_out):
        acc = bias[o]
        for i in range(n_in):
            acc += W[o, i] * a[i]
        h[o] = acc


@numba.njit(**_JIT)
def _icnn(xn, theta, layout, d, smooth, grad, z, s, delta):
    """∇g(xn) into ``grad``; returns g(xn). z, s, delta: scratch of Σ widths.

    z₁ = σ(W₀x + b₀), z_{i+1} = σ(U_i z_i + W_i x + b_i), g = u z_L + w x + b. In ``theta`` from
    offset IC: W stacked over the layers and transposed (dim, Σ widths + 1; g's column last: Wx for
    every unit at once runs over the units in the vector unit, and so does ∇g's Wᵀδ per coordinate),
    b likewise, then U₁ … U_{L−1} and u, each (out, in). z, σ' and δ hold every hidden layer side by side.
    """
    dim, hidden = layout[_DIM], layout[_NIC]
    widths = layout[_WIDTHS + layout[_NFC]: _WIDTHS + layout[_NFC] + hidden]
    total = 0
    for k in range(hidden):
        total += widths[k]
    W = theta[layout[_IC]: layout[_IC] + dim * (total + 1)].reshape((dim, total + 1))
    bias = theta[layout[_IC] + (total + 1) * dim: layout[_IC] + (total + 1) * (dim + 1)]
    inv_d = 1.0 / d
    upos = layout[_IC] + (total + 1) * (dim + 1)
    for o in range(total):  # W x + b of every hidden unit; layer k > 0 adds U_k z_k when its turn comes
        z[o] = bias[o]
    for j in range(dim):
        xj = xn[j]
        for o in range(total):
            z[o] += W[j, o] * xj
    lo = 0
    for k in range(hidden):
        hi = lo + widths[k]
        if k:
            n_in = widths[k - 1]
            plo = lo - n_in
            prev = z[plo: lo]
            U = theta[upos: upos + widths[k] * n_in].reshape((widths[k], n_in))
            for o in range(widths[k]):
                acc = z[lo + o]
                for i in range(n_in):
                    acc += U[o, i] * prev[i]
                z[lo + o] = acc
            upos += widths[k] * n_in
        for o in range(lo, hi):
            z[o], s[o] = _act(z[o], d, inv_d, smooth)
        lo = hi
    n_in = widths[hidden - 1]
    plo = total - n_in
    u = theta[upos: upos + n_in]
    g = bias[total]
    for j in range(dim):
        g += W[j, total] * xn[j]
    for i in range(n_in):
        g += u[i] * z[plo + i]
        delta[plo + i] = u[i] * s[plo + i]
    # backward: δ_i = ∂g/∂(pre-activations of layer i); ∇g = w + Σ_i W_iᵀ δ_i
    hi = total
    for k in range(hidden - 1, 0, -1):  # δ_{k−1} = (U_kᵀ δ_k) ∘ σ'_{k−1}, row by row of U (contiguous)
        lo = hi - widths[k]
        n_in = widths[k - 1]
        plo = lo - n_in
        upos -= widths[k] * n_in
        back = delta[plo: lo]
        U = theta[upos: upos + widths[k] * n_in].reshape((widths[k], n_in))
        for i in range(n_in):
            back[i] = 0.0
        for o in range(widths[k]):
            dl = delta[lo + o]
            for i in range(n_in):
                back[i] += U[o, i] * dl
        for i in range(n_in):
            back[i] *= s[plo + i]
        hi = lo
    for j in range(dim):
        acc = W[j, total]
        for o in range(total):
            acc += W[j, o] * delta[o]
        grad[j] = acc
    return g


@numba.njit(**_JIT)
def _goal(theta, layout, work):
    """h(0), ∇g(y₀) (0 under the value anchor), g(y₀) and y₀ = φ(0) (0 without a warp) into theta's goal
    slot: the goal's terms, computed once per set of weights (``QueryPath``), not on every call."""
    dim = layout[_DIM]
    p = theta[:_NPARAMS]
    out = theta[_GOAL: _GOAL + 3 * dim + 1]
    zero = np.zeros(dim)
    a, b, z, s, delta = _scratch(work, layout)
    _fcnn(zero, theta, layout, a, b, out[:dim])
    y0 = out[2 * dim + 1:]
    y0[:] = 0.0
    if layout[_NWARP]:
        _, _, cache, q, r = _warp_scratch(work, layout)
        _warp_forward(zero, theta, layout, p[_BOUND], y0, cache, q, r)
    g0 = _icnn(y0, theta, layout, p[_D], p[_SMOOTH] > 0.0, out[dim: 2 * dim], z, s, delta)
    if p[_TANGENT] == 0.0:
        out[dim: 2 * dim] = 0.0
    out[2 * dim] = g0


# The work array, the kernels' scratch (one per QueryPath, reused by every call), is laid out here and nowhere
# else: the networks' part (``_scratch``), then the row's vectors (``_row_scratch``), then a warp's
# (``_warp_scratch``); ``work_size`` is its length.

@numba.njit(**_JIT)
def _networks_size(layout):
    """The length of the networks' part of the work array (``_scratch``'s views), where the row's vectors start."""
    return 2 * layout[_WIDE] + 3 * layout[_TOTAL]


@numba.njit(**_JIT)
def _scratch(work, layout):
    """Views of the work array: a, b (widest FCNN layer), z, σ', δ (Σ ICNN widths)."""
    wide, total = layout[_WIDE], layout[_TOTAL]
    return (work[:wide], work[wide: 2 * wide], work[2 * wide: 2 * wide + total],
            work[2 * wide + total: 2 * wide + 2 * total], work[2 * wide + 2 * total: 2 * wide + 3 * total])


@numba.njit(**_JIT)
def _row_scratch(work, layout):
    """Views of the work array after the networks' part, dim each: the normalised state xn, h(xn), ∇g, and
    f̂ and ∇V of the row (``_predict``'s; ``_evaluate`` writes them into its outputs instead)."""
    dim, at = layout[_DIM], _networks_size(layout)
    return (work[at: at + dim], work[at + dim: at + 2 * dim], work[at + 2 * dim: at + 3 * dim],
            work[at + 3 * dim: at + 4 * dim], work[at + 4 * dim: at + 5 * dim])


@numba.njit(**_JIT)
def _warp_scratch(work, layout):
    """Views of the work array after the row's: y, J_φᵀ's argument (dim each), the per-layer record of
    the forward pass (``_warp_forward``), q (2 dim), r (width)."""
    dim, width = layout[_DIM], layout[_WWIDTH]
    at = _networks_size(layout) + 5 * dim  # after the row's five vectors
    cache = work[at + 2 * dim: at + 2 * dim + layout[_NWARP] * _record_size(layout)]
    end = at + 2 * dim + cache.shape[0]
    return work[at: at + dim], work[at + dim: at + 2 * dim], cache, work[end: end + 2 * dim], work[end + 2 * dim: end + 2 * dim + width]


def work_size(layout: np.ndarray) -> int:
    """The work array's length for a packed model's ``layout`` (the sum of the three functions' views)."""
    dim, width, layers = int(layout[_DIM]), int(layout[_WWIDTH]), int(layout[_NWARP])
    warp = 4 * dim + width + layers * int(_record_size(layout)) if layers else 0
    return int(_networks_size(layout)) + 5 * dim + warp


# A coupling layer's weights are read from theta by offset, not through views (a view costs a reference count
# each, and the layers' loops are a few units long): lasa/GShape-sized, a warped query took 5.3 instead of 5.8 µs.

@numba.njit(**_JIT)
def _warp_offsets(layout, layer):
    """Coupling layer ``layer`` of a packed φ: where its coordinate lists a, b start in the layout, |a|, |b|,
    and where its weights W1 (width, |a|), b1, W2 (2|b|, width; s's rows first), b2 start in theta."""
    width = layout[_WWIDTH]
    at = layout[_WLAYERS] + layer * (3 + layout[_DIM])
    pos, na, nb = layout[at], layout[at + 1], layout[at + 2]
    b1 = pos + width * na
    w2 = b1 + width
    return at + 3, at + 3 + na, na, nb, pos, b1, w2, w2 + 2 * nb * width


@numba.njit(**_JIT)
def _record_size(layout):
    """The length of one coupling layer's record in the warp's cache: x_b, exp(s), s' (dim each), the hidden units."""
    return 3 * layout[_DIM] + layout[_WWIDTH]


@numba.njit(**_JIT)
def _record_offsets(layout, layer):
    """Where layer ``layer``'s record starts in the warp's cache (``_warp_scratch``): x_b (dim), the hidden
    units (width), exp(s) (dim), s' (dim)."""
    dim, width = layout[_DIM], layout[_WWIDTH]
    at = layer * _record_size(layout)
    return at, at + dim, at + dim + width, at + 2 * dim + width


@numba.njit(**_JIT)
def _warp_forward(xn, theta, layout, bound, y, cache, q, r):
    """y = φ(xn); ``cache`` keeps per layer x_b, the hidden units, exp(s) and s' (dim, width, dim, dim) for
    ``_warp_vjp``; q (2 dim), r (width): scratch."""
    dim, width = layout[_DIM], layout[_WWIDTH]
    for j in range(dim):
        y[j] = xn[j]
    for layer in range(layout[_NWARP]):
        ia, ib, na, nb, w1, b1, w2, b2 = _warp_offsets(layout, layer)
        xb, h, es, ds = _record_offsets(layout, layer)
        for o in range(width):
            acc = theta[b1 + o]
            for i in range(na):
                acc += theta[w1 + o * na + i] * y[layout[ia + i]]
            r[o] = acc
        _tanh_layer(r, cache[h: h + width], width)
        for i in range(nb):
            raw = theta[b2 + i]
            for o in range(width):
                raw += theta[w2 + i * width + o] * cache[h + o]
            q[i] = raw
        _tanh_layer(q, q[nb:], nb)
        for i in range(nb):
            t = theta[b2 + nb + i]
            for o in range(width):
                t += theta[w2 + (nb + i) * width + o] * cache[h + o]
            th = q[nb + i]
            cache[es + i] = math.exp(bound * th)
            cache[ds + i] = bound * (1.0 - th * th)
            j = layout[ib + i]
            cache[xb + i] = y[j]
            y[j] = y[j] * cache[es + i] + t


@numba.njit(**_JIT)
def _warp_vjp(g, theta, layout, cache, q, r):
    """g ← J_φᵀ g in place (with respect to y in, to x out), from ``_warp_forward``'s record; q, r: scratch."""
    dim, width = layout[_DIM], layout[_WWIDTH]
    for layer in range(layout[_NWARP] - 1, -1, -1):
        ia, ib, na, nb, w1, _, w2, _ = _warp_offsets(layout, layer)
        xb, h, es, ds = _record_offsets(layout, layer)
        for i in range(nb):  # with respect to the layer's (s, t)
            gb = g[layout[ib + i]]
            q[i] = gb * cache[xb + i] * cache[es + i] * cache[ds + i]
            q[nb + i] = gb
        for o in range(width):
            acc = 0.0
            for i in range(2 * nb):
                acc += q[i] * theta[w2 + i * width + o]
            r[o] = acc * (1.0 - cache[h + o] * cache[h + o])
        for i in range(na):
            acc = 0.0
            for o in range(width):
                acc += r[o] * theta[w1 + o * na + i]
            g[layout[ia + i]] += acc
        for i in range(nb):
            g[layout[ib + i]] *= cache[es + i]


@numba.njit(**_JIT)
def _row(x, r, theta, layout, work, fhat, grad_v):
    """One state x[r] (data units): f̂ and ∇V into fhat, grad_v (normalised units); returns
    (V, c, at_goal) with c the projection's coefficient, so that f = f̂ − c ∇V."""
    dim = layout[_DIM]
    p, goal, scale = _header(theta, dim)
    alpha, eps, d, damping, start, beta = p[_ALPHA], p[_EPS], p[_D], p[_DAMPING], p[_START], p[_BETA]
    smooth = p[_SMOOTH] > 0.0
    a, b, z, s, delta = _scratch(work, layout)
    xn, h, grad, _, _ = _row_scratch(work, layout)
    h0, grad0, g0 = goal[:dim], goal[dim: 2 * dim], goal[2 * dim]
    nx = 0.0
    at_goal = True
    for j in range(dim):
        xn[j] = x[r, j] / scale[j]
        nx += xn[j] * xn[j]
        at_goal = at_goal and x[r, j] == 0.0
    _fcnn(xn, theta, layout, a, b, h)
    if layout[_NWARP]:
        v, c = _warped_row(xn, nx, h, theta, layout, work, fhat, grad_v)
        return v, c, at_goal
    g = _icnn(xn, theta, layout, d, smooth, grad, z, s, delta)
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
        fhat[j] = fj
        grad_v[j] = gj
        dot += gj * fj
        norm2 += gj * gj
    # ∇V vanishes only at the goal, where f̂ = 0 as well: no correction there, and no 0/0
    c = max(dot + alpha * v + beta * eps * nx, 0.0) / norm2 if norm2 > 0.0 else 0.0
    return v, c, at_goal


@numba.njit(**_JIT)
def _warped_row(xn, nx, h, theta, layout, work, fhat, grad_v):
    """``_row`` for a warped model, from the normalised state xn (‖xn‖² = nx) and h(xn): V on y = φ(x)
    measured from y₀ = φ(0), ∇V through J_φᵀ; returns (V, c). Apart so that the plain row's
    compiled code, and with it every plain model's last bit, stays as it was before warps."""
    dim = layout[_DIM]
    p, goal, _ = _header(theta, dim)
    alpha, eps, d, damping, start, beta = p[_ALPHA], p[_EPS], p[_D], p[_DAMPING], p[_START], p[_BETA]
    smooth = p[_SMOOTH] > 0.0
    a, b, z, s, delta = _scratch(work, layout)
    _, _, grad, _, _ = _row_scratch(work, layout)
    y, gy, cache, q, r = _warp_scratch(work, layout)
    h0, grad0, g0, y0 = goal[:dim], goal[dim: 2 * dim], goal[2 * dim], goal[2 * dim + 1:]
    _warp_forward(xn, theta, layout, p[_BOUND], y, cache, q, r)
    g = _icnn(y, theta, layout, d, smooth, grad, z, s, delta)
    u, ny = g - g0, 0.0
    for j in range(dim):
        y[j] -= y0[j]
        u -= grad0[j] * y[j]
        ny += y[j] * y[j]
    sig, dsig = _act(u, d, 1.0 / d, smooth)
    for j in range(dim):
        gy[j] = dsig * (grad[j] - grad0[j]) + 2.0 * eps * y[j]
    _warp_vjp(gy, theta, layout, cache, q, r)
    kappa = damping
    if damping != 0.0 and start > 0.0:
        t = min(max((math.sqrt(nx) - start) / (RAMP_WIDTH * start), 0.0), 1.0)
        kappa = damping * t * t * (3.0 - 2.0 * t)
    dot = norm2 = 0.0
    for j in range(dim):
        fj = h[j] - h0[j] - kappa * xn[j]
        fhat[j] = fj
        grad_v[j] = gy[j]
        dot += gy[j] * fj
        norm2 += gy[j] * gy[j]
    v = sig + eps * ny
    c = max(dot + alpha * v + beta * eps * nx, 0.0) / norm2 if norm2 > 0.0 else 0.0
    return v, c


@numba.njit(**_JIT)
def _predict(x, theta, layout, work, f):
    """f at the rows of x, data units in and out: the control loop's path (nothing else is written)."""
    dim = layout[_DIM]
    scale = _header(theta, dim)[2]
    _, _, _, fhat, grad_v = _row_scratch(work, layout)
    for r in range(x.shape[0]):
        _, c, at_goal = _row(x, r, theta, layout, work, fhat, grad_v)
        for j in range(dim):
            f[r, j] = 0.0 if at_goal else (fhat[j] - c * grad_v[j]) * scale[j]


@numba.njit(cache=True, nogil=True)
def _euler(x0, dt, theta, layout, work, out):
    """Euler steps x_{k+1} = x_k + dt[:, k] f(x_k) from the rows of x0, each state into out (n, K + 1, dim).

    ``rollout.euler``'s arithmetic with ``_predict`` inside one loop, bit for bit (no fastmath here: a
    contracted multiply-add would round otherwise), and without the GIL: a fit scores its checkpoints in a
    thread beside the training (``IL2S._train_and_select``)."""
    n, dim = x0.shape
    x = x0.copy()
    f = np.empty((n, dim))
    out[:, 0] = x0
    for k in range(dt.shape[1]):
        _predict(x, theta, layout, work, f)
        for i in range(n):
            for j in range(dim):
                x[i, j] = x[i, j] + dt[i, k] * f[i, j]
                out[i, k + 1, j] = x[i, j]


@numba.njit(**_JIT)
def _evaluate(x, theta, layout, work, f, fhat, V, grad_v, corr):
    """f, f̂, V, ∇V and the correction term f̂ − f at the rows of x (data units in and out)."""
    dim = layout[_DIM]
    scale = _header(theta, dim)[2]
    for r in range(x.shape[0]):
        v, c, at_goal = _row(x, r, theta, layout, work, fhat[r], grad_v[r])
        for j in range(dim):
            f[r, j] = 0.0 if at_goal else (fhat[r, j] - c * grad_v[r, j]) * scale[j]
            corr[r, j] = c * grad_v[r, j] * scale[j]
            fhat[r, j] *= scale[j]
            grad_v[r, j] /= scale[j]
        V[r] = v


@numba.njit(**_JIT)
def _header(theta, dim):
    """Views of a packed theta's parameter vector, goal terms and scale."""
    return theta[:_NPARAMS], theta[_GOAL: _GOAL + 3 * dim + 1], theta[_GOAL + 3 * dim + 1: _GOAL + 4 * dim + 1]


def _pack(params, fc_w, fc_b, ic_W, ic_b, ic_U, scale, warp=()) -> tuple[np.ndarray, np.ndarray]:
    """Everything a query needs in one float64 vector ``theta`` (the parameter vector, room for the
    goal's terms, the scale, the FCNN's layers, the ICNN, the warp's coupling layers) and its ``layout``
    (int64: the indices _DIM … _WLAYERS, the FCNN's and the ICNN's widths, a record per coupling layer): a
    compiled call unboxes two arrays instead of a dozen, several inside tuples (about a microsecond per
    call here). ``warp``: per coupling layer (a, b, W1, b1, W2, b2), as ``networks.Warp`` holds them."""
    dim = ic_W.shape[1]
    widths = [int(u.shape[1]) for u in ic_U]  # U_i (w_{i+1}, w_i); u (1, w_L)
    # the hidden layers' weights and the ICNN's W transposed, as ``_fcnn`` and ``_icnn`` read them
    fc_parts = [part for k, (w, b) in enumerate(zip(fc_w, fc_b))
                for part in ((w.T if k < len(fc_w) - 1 else w).ravel(), b)]
    head = [params, np.zeros(3 * dim + 1), scale]
    ic_parts = [ic_W.T.ravel(), ic_b, *(u.ravel() for u in ic_U)]
    fc_out = [int(w.shape[0]) for w in fc_w]
    header = np.zeros(_WIDTHS, np.int64)
    header[_DIM], header[_NFC], header[_NIC] = dim, len(fc_w), len(widths)
    header[_FC] = sum(h.size for h in head)
    header[_IC] = header[_FC] + sum(p.size for p in fc_parts)
    header[_WIDE], header[_TOTAL] = max(dim, *fc_out), sum(widths)
    header[_NWARP] = len(warp)
    header[_WWIDTH] = warp[0][2].shape[0] if warp else 0
    header[_WLAYERS] = _WIDTHS + len(fc_out) + len(widths)
    pos, warp_parts, records = header[_IC] + sum(p.size for p in ic_parts), [], []
    for a, b, *weights in warp:
        records += [pos, len(a), len(b), *a, *b]
        warp_parts += [w.ravel() for w in weights]
        pos += sum(w.size for w in weights)
    theta = np.concatenate([*head, *fc_parts, *ic_parts, *warp_parts])
    return np.ascontiguousarray(theta), np.concatenate([header, fc_out, widths, records]).astype(np.int64)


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
        # the near-goal rate is part of the trained model (files before 0.6 were trained without it)
        beta = float(state["beta"]) if "beta" in state else 0.0
        # a warped V (0.11): per coupling layer its masks and weights; files before 0.11 have none
        layers = int(state["warp_layers"]) if "warp_layers" in state else 0
        self.warp = tuple((a, b, *(np.ascontiguousarray(state[f"warp{i}_{n}"], dtype=float) for n in WARP_WEIGHTS))
                          for i, (a, b) in enumerate(coupling_masks(self.dim, layers)))
        bound = float(state["warp_bound"]) if layers else 0.0
        params = np.array([alpha, eps, d, damping, start, kind == "smooth_relu", anchor == "tangent", beta, bound],
                          float)
        self.smooth = kind == "smooth_relu"
        self.theta, self.layout = _pack(params, self.fc_w, self.fc_b, self.ic_W, self.ic_b, self.ic_U, self.scale,
                                        self.warp)
        # scratch of the compiled kernels, reused by every call: they hold the GIL (no nogil), so two
        # threads never run them on one model at once
        self.work = np.empty(work_size(self.layout))
        # the goal's own terms h(0), ∇g(0), g(0) are functions of the final weights: computed once here
        # (when a model is fitted or loaded, never before training), not on every call
        _goal(self.theta, self.layout, self.work)
        self.params, self.goal, _ = _header(self.theta, self.dim)  # views

    def _run(self, x: np.ndarray):
        x = np.ascontiguousarray(x)
        if len(x) >= BATCH:
            return self._batch(x)
        n = len(x)
        f, fhat, grad_v = np.empty((n, self.dim)), np.empty((n, self.dim)), np.empty((n, self.dim))
        V, corr = np.empty(n), np.empty((n, self.dim))
        _evaluate(x, self.theta, self.layout, self.work, f, fhat, V, grad_v, corr)
        return f, fhat, V, grad_v, corr

    def _batch(self, x: np.ndarray):
        """The kernel's expression vectorised over rows (numpy, BLAS), with the same goal terms."""
        alpha, eps, d, damping, start = self.params[:5]
        X = x / self.scale
        h = X
        for k, (w, b) in enumerate(zip(self.fc_w, self.fc_b)):
            h = h @ w.T + b
            if k < len(self.fc_w) - 1:
                np.tanh(h, out=h)
        warp = self._warp_forward(X) if self.warp else None
        Y = X if warp is None else warp[0]  # where the ICNN is evaluated: x, or y = φ(x)
        P = Y @ self.ic_W.T + self.ic_b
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
        Xn, n = X, len(x)
        nx = np.einsum("ij,ij->i", Xn, Xn)
        kappa = np.full(n, damping)
        if damping and start > 0:
            t = np.clip((np.sqrt(nx) - start) / (RAMP_WIDTH * start), 0.0, 1.0)
            kappa = damping * t * t * (3.0 - 2.0 * t)
        h0, grad0, g0, y0 = self._goal_terms()
        if warp is not None:
            Y = Y - y0  # measured from the goal's y₀
            ny = np.einsum("ij,ij->i", Y, Y)
        else:
            Y, ny = Xn, nx
        u = g - g0 - Y @ grad0
        sig, dsig = _act_array(u, d, self.smooth)
        V = sig + eps * ny
        fhat = h - h0 - kappa[:, None] * Xn
        grad_v = dsig[:, None] * (grad - grad0) + 2.0 * eps * Y
        at_goal = ~x.any(axis=1)
        if warp is not None:
            grad_v = self._warp_vjp(grad_v, warp)
            # at the goal φ(0) − y₀ and g(φ(0)) − g(y₀) are 0 exactly in the kernel, not through BLAS
            V[at_goal], grad_v[at_goal] = 0.0, 0.0
        norm2 = np.einsum("ij,ij->i", grad_v, grad_v)
        viol = np.maximum(np.einsum("ij,ij->i", grad_v, fhat) + alpha * V + self.params[_BETA] * eps * nx, 0.0)
        c = np.divide(viol, norm2, out=np.zeros(n), where=norm2 > 0.0)
        f = (fhat - c[:, None] * grad_v) * self.scale
        f[at_goal] = 0.0  # the goal stays an exact equilibrium whatever BLAS rounds
        return f, fhat * self.scale, V, grad_v / self.scale, c[:, None] * grad_v * self.scale

    def _goal_terms(self):
        """h(0), ∇g(y₀), g(y₀) and y₀ (0 without a warp): views of theta's goal slot."""
        dim = self.dim
        return self.goal[:dim], self.goal[dim: 2 * dim], self.goal[2 * dim], self.goal[2 * dim + 1:]

    def _warp_forward(self, X: np.ndarray):
        """φ at the rows of X, vectorised (``_warp_forward``'s expression) and each layer's record for ``_warp_vjp``."""
        bound, Y, saved = self.params[_BOUND], X.copy(), []
        for a, b, W1, b1, W2, b2 in self.warp:
            H = np.tanh(Y[:, a] @ W1.T + b1)
            O = H @ W2.T + b2
            th = np.tanh(O[:, : len(b)])
            es = np.exp(bound * th)
            saved.append((Y[:, b], H, es, bound * (1.0 - th * th)))
            Y[:, b] = Y[:, b] * es + O[:, len(b):]
        return Y, saved

    def _warp_vjp(self, G: np.ndarray, warp) -> np.ndarray:
        """J_φᵀ G at the rows of ``warp`` (``_warp_forward``'s result), layer by layer backwards."""
        G = G.copy()
        for (a, b, W1, _, W2, _), (xb, H, es, ds) in zip(reversed(self.warp), reversed(warp[1])):
            gb = G[:, b]
            q = np.concatenate([gb * xb * es * ds, gb], axis=1)
            G[:, a] += ((q @ W2) * (1.0 - H * H)) @ W1
            G[:, b] = gb * es
        return G

    def predict(self, x: np.ndarray) -> np.ndarray:
        if len(x) >= BATCH:
            return self._batch(np.ascontiguousarray(x))[0]
        f = np.empty((len(x), self.dim))
        _predict(x, self.theta, self.layout, self.work, f)  # any strides: numba compiles per layout
        return f

    def euler(self, x0: np.ndarray, dt: np.ndarray) -> np.ndarray:
        """``dsbench.rollout.euler(self.predict, x0, dt)``, the same bits (tested), in one compiled loop that
        releases the GIL; fewer than ``BATCH`` starts (the compiled row path), else through ``rollout.euler``."""
        x0, dt = np.ascontiguousarray(x0, dtype=float), np.ascontiguousarray(dt, dtype=float)
        if len(x0) >= BATCH:
            from dsbench import rollout

            return rollout.euler(self.predict, x0, dt)
        out = np.empty((len(x0), dt.shape[1] + 1, self.dim))
        # scratch of its own: the loop runs without the GIL, beside any other call on this model
        _euler(x0, dt, self.theta, self.layout, np.empty_like(self.work), out)
        return out

    def parts(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """f̂, V, ∇V, the correction term (what the projection subtracts from f̂) and f at the rows of x (data units)."""
        f, fhat, V, grad_v, corr = self._run(x)
        return {"nominal": fhat, "V": V, "grad_V": grad_v, "correction": corr, "f": f}

    def lyapunov(self, x: np.ndarray) -> np.ndarray:
        return self.parts(x)["V"]
