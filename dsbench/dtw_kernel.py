"""The DTW dynamic programme of ``tslearn.metrics.dtw``, compiled here with numba's on-disk cache.

tslearn's own kernel is a numba closure over other dispatchers; numba keys a closure's cache entry
on its cells, and a dispatcher pickles with a fresh uuid in every process, so it can never be
cached: every worker compiled it again (tens of seconds on a busy 2-core machine). This is the
same recurrence with the same floating-point operations in the same order (no fastmath), so it
returns tslearn's values bit for bit (tests/test_dtw_kernel.py), keeping two rows instead of the
whole matrix.
"""

import numpy as np

from dsbench.jit import njit_cached


@njit_cached(nogil=True)
def dtw_cost(s1: np.ndarray, s2: np.ndarray) -> float:
    """Smallest sum over a warping path of squared Euclidean distances between (n, d) and (m, d)."""
    n, m = s1.shape[0], s2.shape[0]
    prev = np.full(m + 1, np.inf)
    prev[0] = 0.0
    cur = np.empty(m + 1)
    for i in range(n):
        cur[0] = np.inf
        for j in range(m):
            dist = 0.0
            for k in range(s1.shape[1]):
                diff = s1[i, k] - s2[j, k]
                dist += diff * diff
            # tslearn: cum[i+1, j+1] = dist; cum[i+1, j+1] += min(cum[i, j+1], cum[i+1, j], cum[i, j])
            cur[j + 1] = dist + min(prev[j + 1], cur[j], prev[j])
        prev, cur = cur, prev
    return prev[m]
