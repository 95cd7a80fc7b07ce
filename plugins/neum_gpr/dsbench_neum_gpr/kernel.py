"""The single-state query of NEUM-GPR compiled with numba, for the 500 Hz control loop.

Through numpy one state costs some twenty array calls (the GP mean, V's gradient, the
correction) of about a microsecond each; one compiled call does the same arithmetic. It reads
three arrays that ``NeumGPR._prepare`` packs from the fitted model (at fit and at load, never per
query) and evaluates the formulas of the batch path (``PosteriorMean._block``,
``Energy.gradient``, ``NeumGPR._correction``), in another summation order only: the two agree to
rounding, and f(0) = 0 exactly, as in the batch path.

* ``G`` (d + 1, N), one column per kernel point of the GP mean: [X_k/ℓ_j, α_k], the points of
  output j in its block of ``sizes`` (columns, so the loops over the points are SIMD loops);
* ``E`` (H, d + 3), one row per unit of V: [A_i0/s, A_i,1:/s, b_i, w_i];
* ``c``: [1/R, vscale, ρ speed, ε, α/S², D, sizes (D), then per output s_j and 1/ℓ_j (d)].

The GP mean needs one exp per kernel point (hundreds), which dominates the query. libm's exp is
a scalar call that LLVM cannot vectorise, so :func:`exp_into` computes it in a plain loop that it
does: Cody–Waite reduction a = k ln 2 + r, |r| ≤ ln 2 / 2, the degree-13 Taylor polynomial of
e^r (truncation below 1e-17 relative) and 2^k assembled in the exponent bits. It agrees with
numpy's exp to 1 ulp on [−700, 0] (the tests check it).
"""

from __future__ import annotations

import math

import numba
import numpy as np


_INV_LN2 = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # ln 2 split so that k · _LN2_HI is exact for |k| < 2^20
_LN2_LO = 1.90821492927058770002e-10
_ROUND = 6755399441055744.0  # 1.5 · 2^52: a + _ROUND rounds a to an integer, held in the low mantissa bits
_ROUND_BITS = 0x4338000000000000  # the bits of _ROUND
_FLOOR = -700.0  # exp(−700) ≈ 1e-304, still a normal number; lower arguments are clamped to it


@numba.njit(cache=True, fastmath={"contract"})
def exp_into(a, out, tmp):
    """out[i] = exp(a[i]) for a[i] ≤ 0 (clamped below at −700), to 1 ulp, in loops LLVM vectorises.

    ``tmp`` is scratch of the same length. Only FMA contraction is allowed here: reassociation
    would fold (a + _ROUND) − _ROUND and the split of ln 2 away."""
    n = a.shape[0]
    for i in range(n):
        ai = max(a[i], _FLOOR)
        out[i] = ai
        tmp[i] = ai * _INV_LN2 + _ROUND
    bits = tmp.view(np.int64)
    scale = a.view(np.int64)  # a is consumed: its storage receives 2^k
    for i in range(n):
        scale[i] = (bits[i] - _ROUND_BITS + 1023) << 52
    powers = scale.view(np.float64)
    for i in range(n):
        k = tmp[i] - _ROUND
        r = (out[i] - k * _LN2_HI) - k * _LN2_LO
        p = 1.0 / 6227020800.0
        p = p * r + 1.0 / 479001600.0
        p = p * r + 1.0 / 39916800.0
        p = p * r + 1.0 / 3628800.0
        p = p * r + 1.0 / 362880.0
        p = p * r + 1.0 / 40320.0
        p = p * r + 1.0 / 5040.0
        p = p * r + 1.0 / 720.0
        p = p * r + 1.0 / 120.0
        p = p * r + 1.0 / 24.0
        p = p * r + 1.0 / 6.0
        p = p * r + 0.5
        p = p * r + 1.0
        p = p * r + 1.0
        out[i] = p * powers[i]
    return out


@numba.njit(cache=True, fastmath={"contract", "reassoc"})
def _dot(a, b):
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


def pack_scalars(in_scale, out_scale, rho_speed, eps, quad, sizes, outputscale, inv_l) -> np.ndarray:
    """The kernel's ``c`` (inv_l: (D, d), as ``PosteriorMean.inv_l``)."""
    per_output = np.column_stack([outputscale, inv_l]).ravel()
    return np.concatenate([[in_scale, out_scale, rho_speed, eps, quad, len(sizes)],
                           np.asarray(sizes, dtype=float), per_output])


@numba.njit(cache=True, error_model="numpy")  # IEEE division, as numpy: a NaN state gives NaN, never an exception
def predict_one(x, G, E, c):
    """predict at the single state x (1, d), in data units; returns (1, d)."""
    d = x.shape[1]
    res = np.zeros((1, d))
    at_goal = True
    for i in range(d):
        if x[0, i] != 0.0:
            at_goal = False
    if at_goal:  # the goal is an equilibrium exactly
        return res
    in_scale, out_scale, rho_speed, eps, quad = c[0], c[1], c[2], c[3], c[4]
    D = int(c[5])
    # the GP mean f̂ at x / R, output by output (PosteriorMean._block)
    fhat = np.empty(d)
    size = 0
    for j in range(D):
        size = max(size, int(c[6 + j]))
    arg = np.empty(size)
    ker = np.empty(size)
    tmp = np.empty(size)
    row = 0
    for j in range(D):
        base = 6 + D + j * (d + 1)
        n = int(c[6 + j])
        a = arg[:n]
        a[:] = 0.0
        for i in range(d):
            ui = (x[0, i] * in_scale) * c[base + 1 + i]
            g = G[i, row : row + n]
            for k in range(n):
                t = ui - g[k]
                a[k] += t * t
        for k in range(n):
            a[k] *= -0.5
        exp_into(a, ker[:n], tmp[:n])
        fhat[j] = c[base] * _dot(ker[:n], G[d, row : row + n]) * out_scale
        row += n
    # ∇V (neum.Energy.gradient)
    r2 = 0.0
    for i in range(d):
        r2 += x[0, i] * x[0, i]
    r = math.sqrt(r2)
    re = r ** eps
    inv_r = 1.0 / r if r > 0.0 else 0.0  # r underflows to 0 below 1e-154: then Energy.gradient's 0 too
    cvec = np.zeros(d)
    g0 = 0.0
    for h in range(E.shape[0]):
        pre = r * E[h, 0]
        for i in range(d):
            pre += x[0, i] * E[h, 1 + i]
        pre = re * pre + E[h, d + 1]
        ex = math.exp(-2.0 * abs(pre))
        g = E[h, d + 2] * (4.0 * ex / ((1.0 + ex) * (1.0 + ex)))
        g0 += g * E[h, 0]
        for i in range(d):
            cvec[i] += g * E[h, 1 + i]
    cx = 0.0
    for i in range(d):
        cx += cvec[i] * x[0, i]
    radial = ((1.0 + eps) * g0 + eps * cx * inv_r) * (re * inv_r) + 2.0 * quad
    gv = np.empty(d)
    n2 = 0.0
    dot = 0.0
    for i in range(d):
        gv[i] = radial * x[0, i] + re * cvec[i]
        n2 += gv[i] * gv[i]
        dot += gv[i] * fhat[i]
    # the minimum-norm correction (NeumGPR._correction)
    excess = dot + rho_speed * math.sqrt(n2)
    scale = excess / n2 if (excess > 0.0 and n2 > 0.0) else 0.0
    for i in range(d):
        res[0, i] = fhat[i] - scale * gv[i]
    return res
