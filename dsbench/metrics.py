"""Trajectory metrics of the protocol (docs/protocol.md); each works on one (T, d) pair, in the data's units."""

from __future__ import annotations

import numpy as np


def rmse(pred: np.ndarray, ref: np.ndarray) -> float:
    """sqrt(mean_t ‖pred_t − ref_t‖²), both sampled at the same instants; inf for a diverged ``pred``."""
    if not np.all(np.isfinite(pred)):
        return float("inf")  # inf - inf would make it NaN
    return float(np.sqrt(np.mean(np.sum((pred - ref) ** 2, axis=1))))


def dtw(pred: np.ndarray, ref: np.ndarray) -> float:
    """tslearn.metrics.dtw: sqrt of the smallest sum of squared Euclidean distances on a warping path.

    Its recurrence, compiled in :mod:`dsbench.dtw_kernel` so that the compilation is cached on disk
    (tslearn's cannot be): the same values, bit for bit."""
    if not np.all(np.isfinite(pred)):
        return float("inf")
    from dsbench.dtw_kernel import dtw_cost

    a, b = (np.ascontiguousarray(s, dtype=np.float64) for s in (pred, ref))
    a, b = (s[:, None] if s.ndim == 1 else s for s in (a, b))  # (T,) is one-dimensional, as in tslearn
    if not len(a) or not len(b) or a.shape[1] != b.shape[1]:
        raise ValueError(f"dtw needs two non-empty series of one dimension, not {np.shape(pred)} and {np.shape(ref)}")
    return float(np.sqrt(dtw_cost(a, b)))


def frechet(pred: np.ndarray, ref: np.ndarray) -> float:
    """Discrete Fréchet distance (Eiter & Mannila 1994), Euclidean point distance."""
    if not np.all(np.isfinite(pred)):
        return float("inf")
    from dsbench.frechet_kernel import frechet_dp

    d = np.sqrt(((pred[:, None, :] - ref[None, :, :]) ** 2).sum(-1))
    return float(frechet_dp(d))


def resample_arclength(curve: np.ndarray, n: int) -> np.ndarray:
    """n points equally spaced in arc length along a polyline."""
    seg = np.linalg.norm(np.diff(curve, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(curve[:1], n, axis=0)
    keep = np.concatenate([[True], seg > 0])  # np.interp needs increasing abscissae
    s, c = s[keep], curve[keep]
    target = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(target, s, c[:, k]) for k in range(curve.shape[1])])


def sea(pred: np.ndarray, ref: np.ndarray) -> float:
    """Swept error area (2-D): both curves resampled to equal arc length with len(ref) points,
    then the areas of the quadrilaterals between corresponding segments summed (two triangles each)."""
    if pred.shape[1] != 2:
        return float("nan")
    if not np.all(np.isfinite(pred)):
        return float("inf")
    n = len(ref)
    a, b = resample_arclength(pred, n), resample_arclength(ref, n)

    def tri(p, q, r):
        return 0.5 * np.abs((q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0]))

    return float(np.sum(tri(a[:-1], a[1:], b[1:]) + tri(a[:-1], b[1:], b[:-1])))
