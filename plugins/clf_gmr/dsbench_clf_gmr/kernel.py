"""The single-state query of CLF-GMR compiled with numba, for the 500 Hz control loop.

Through numpy one state costs about twenty array calls of a microsecond or so each, whatever the
arithmetic (K = 10 Gaussians, d = 2); one compiled call does the same work. It reads the tables
that ``CLFGMR._build`` prepares from the fitted model (at fit and at load, never per query) and
evaluates exactly the formulas of the batch path (``CLFGMR._fields`` and ``_correction``), only in
another summation order: the two agree to rounding (about 1e-15 relative), and f(0) = 0 exactly,
as in the batch path.

Everything the kernel needs is in three arrays, so one call types only four arguments:

* ``Z`` (d² + d + 1, K + L + 2): φ(x̃) @ Z = [GMR logits, g_1..g_L, x̃ᵀP⁰x̃, ‖x̃‖²];
* ``M`` ((K + L)(d + 1), 2d): ([h, max(g, 0)] ⊗ [x̃, 1]) @ M = [GMR velocity, ∇V];
* ``c``: the scalars, in the order of ``SCALARS``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: the layout of the kernel's scalar vector ``c``
SCALARS = ("inv_s", "bump", "goal_rate", "rho_s", "kappa0", "decay2", "min_cos", "restore_speed", "K")


@numba.njit(cache=True, error_model="numpy")  # IEEE division, as numpy: a NaN state gives NaN, never an exception
def predict_one(x, Z, M, c):
    """predict at the single state x (1, d), in data units; returns (1, d)."""
    d = x.shape[1]
    dd = d * d
    inv_s, bump, rate, rho_s, kappa0, decay2, min_cos = c[0], c[1], c[2], c[3], c[4], c[5], c[6]
    restore = c[7] != 0.0
    K = int(c[8])
    nz = Z.shape[1]
    L = nz - K - 2
    xs = np.empty(d)
    for i in range(d):
        xs[i] = x[0, i] * inv_s
    # z = φ(x̃) @ Z, φ = [vec(x̃ x̃ᵀ), x̃, 1]
    z = np.empty(nz)
    for j in range(nz):
        s = Z[dd + d, j]
        for i in range(d):
            t = Z[dd + i, j]
            for k in range(d):
                t += xs[k] * Z[i * d + k, j]
            s += xs[i] * t
        z[j] = s
    # a = [softmax(logits), max(g, 0)]
    a = np.empty(K + L)
    top = z[0]
    for k in range(1, K):
        top = max(top, z[k])
    total = 0.0
    for k in range(K):
        a[k] = math.exp(z[k] - top)
        total += a[k]
    for k in range(K):
        a[k] /= total
    V = z[K + L]
    for l in range(L):
        g = max(z[K + l], 0.0)
        a[K + l] = g
        V += g * g
    r2 = z[K + L + 1]
    # out = (a ⊗ [x̃, 1]) @ M = [GMR velocity (d), ∇V (d)]
    out = np.zeros(2 * d)
    for b in range(K + L):
        ab = a[b]
        if ab == 0.0:
            continue
        row = b * (d + 1)
        for m in range(2 * d):
            t = M[row + d, m]
            for i in range(d):
                t += xs[i] * M[row + i, m]
            out[m] += ab * t
    # the goal blend, the margin and the correction: CLFGMR._fields / _margin / _correction
    w = math.exp(-bump * r2)
    f = np.empty(d)
    vdot = 0.0
    n2 = 0.0
    nf2 = 0.0
    for i in range(d):
        gi = out[i]
        f[i] = gi + w * (rate * x[0, i] - gi)
        vdot += out[d + i] * f[i]
        n2 += out[d + i] * out[d + i]
        nf2 += f[i] * f[i]
    rho = -rho_s * math.expm1(-kappa0 * r2) * math.sqrt(n2)
    rho = max(rho, decay2 * V)
    if min_cos > 0:
        rho = max(rho, min_cos * math.sqrt(n2 * nf2))
    lam = vdot + rho
    res = np.empty((1, d))
    if lam > 0.0 and n2 > 0.0:
        lam /= n2
        nc2 = 0.0
        for i in range(d):
            res[0, i] = f[i] - lam * out[d + i]
            nc2 += res[0, i] * res[0, i]
        if restore and nc2 > 0.0:
            alpha = math.sqrt(nf2) / math.sqrt(nc2)
            if alpha > 1.0:
                for i in range(d):
                    res[0, i] *= alpha
    else:
        for i in range(d):
            res[0, i] = f[i]
    return res
