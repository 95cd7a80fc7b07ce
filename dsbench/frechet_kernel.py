"""The discrete Fréchet dynamic programme, compiled with numba (cached on disk: :mod:`dsbench.jit`)."""

import numpy as np

from dsbench.jit import njit_cached


@njit_cached()
def frechet_dp(d: np.ndarray) -> float:
    """ca[i, j] = max(d[i, j], min(ca[i-1, j], ca[i-1, j-1], ca[i, j-1])); returns ca[-1, -1]."""
    n, m = d.shape
    prev = np.empty(m)
    prev[0] = d[0, 0]
    for j in range(1, m):
        prev[j] = max(prev[j - 1], d[0, j])
    for i in range(1, n):
        cur = np.empty(m)
        cur[0] = max(prev[0], d[i, 0])
        for j in range(1, m):
            cur[j] = max(d[i, j], min(prev[j], prev[j - 1], cur[j - 1]))
        prev = cur
    return prev[m - 1]
