"""Explicit Euler rollouts of a learned DS, batched over trajectories."""

from __future__ import annotations

import numpy as np


def euler(predict, x0: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """Integrate x_{k+1} = x_k + dt_k f(x_k) for a batch.

    x0: (n, d) starts; dt: (n, K) per-trajectory steps (or (K,) shared). Returns (n, K + 1, d).
    A trajectory whose state turns non-finite keeps that value (it is scored as diverged).
    """
    x0 = np.asarray(x0, dtype=float)
    dt = np.asarray(dt, dtype=float)
    if dt.ndim == 1:
        dt = np.broadcast_to(dt, (len(x0), len(dt)))
    n, steps = dt.shape
    out = np.empty((n, steps + 1, x0.shape[1]))
    out[:, 0] = x0
    x = x0.copy()
    with np.errstate(all="ignore"):
        for k in range(steps):
            x = x + dt[:, k : k + 1] * predict(x)
            out[:, k + 1] = x
    return out


def reproduce(predict, demos) -> list[np.ndarray]:
    """Protocol v1 reproductions: from each demo's first sample, at its own dt, as many samples."""
    lengths = [len(d) for d in demos]
    steps = max(lengths) - 1
    dt = np.zeros((len(lengths), steps))
    for i, d in enumerate(demos):
        dt[i, : len(d) - 1] = d.dt  # padding with dt = 0 holds a shorter demo still
    traj = euler(predict, np.stack([d.x[0] for d in demos]), dt)
    return [traj[i, : n] for i, n in enumerate(lengths)]


def extended(predict, x0: np.ndarray, mean_dt: np.ndarray, steps: int) -> np.ndarray:
    """Final states after ``steps`` Euler steps of the given per-start dt: (n, d)."""
    dt = np.repeat(np.asarray(mean_dt, dtype=float)[:, None], steps, axis=1)
    return euler(predict, x0, dt)[:, -1]
