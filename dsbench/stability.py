"""Numerical checks of a learner's stability certificate, used by tests and by the robot runners.

A certified learner's ``lyapunov(x)`` must give V(0) = 0, V > 0 elsewhere, and V decreasing
along the learned flow. The decrease is checked by a short Euler step along f (no gradients
needed): V(x + h f(x)) < V(x) for states away from the goal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class CertificateReport:
    ok: bool
    reason: str
    n_states: int
    worst_decrease: float  # max over states of (V(x + h f) − V(x)) / h, should be < 0


def sample_box(demos, n: int, scale: float = 3.0, seed: int = 0) -> np.ndarray:
    lo, hi = demos.bounds
    lo, hi = np.minimum(lo, 0), np.maximum(hi, 0)
    centre, half = (lo + hi) / 2, (hi - lo) / 2 * scale
    return centre + np.random.default_rng(seed).uniform(-1, 1, size=(n, demos.dim)) * half


def check_certificate(learner, demos, *, n: int = 2000, scale: float = 3.0, seed: int = 0) -> CertificateReport:
    """Check V(0)=0, V>0 and the decrease of V along f at ``n`` states of the scaled demo box."""
    if not getattr(learner, "certified", False) or not hasattr(learner, "lyapunov"):
        return CertificateReport(False, f"{type(learner).__name__} declares no Lyapunov certificate", 0, float("nan"))
    d = demos.dim
    size = demos.workspace_size
    v0 = float(np.asarray(learner.lyapunov(np.zeros((1, d))))[0])
    if not np.isfinite(v0) or abs(v0) > 1e-9:
        return CertificateReport(False, f"V(0) = {v0!r}, not 0", 1, float("nan"))
    x = sample_box(demos, n, scale, seed)
    x = x[np.linalg.norm(x, axis=1) > 1e-3 * size]
    v = np.asarray(learner.lyapunov(x), dtype=float)
    if not np.all(np.isfinite(v)):
        return CertificateReport(False, "V is not finite at some states", len(x), float("nan"))
    if np.any(v <= 0):
        i = int(np.argmin(v))
        return CertificateReport(False, f"V({x[i].tolist()}) = {v[i]:.3g} is not positive", len(x), float("nan"))
    f = np.asarray(learner.predict(x), dtype=float)
    if not np.all(np.isfinite(f)):
        return CertificateReport(False, "predict is not finite at some states", len(x), float("nan"))
    if np.any(np.linalg.norm(learner.predict(np.zeros((1, d)))) > 1e-9 * size):
        return CertificateReport(False, "predict(0) is not 0: the goal is not an equilibrium", len(x), float("nan"))
    speed = np.linalg.norm(f, axis=1, keepdims=True)
    h = 1e-4 * size / np.maximum(speed, 1e-12)  # a step of 1e-4 workspace sizes along f
    v_next = np.asarray(learner.lyapunov(x + h * f), dtype=float)
    rate = (v_next - v) / h[:, 0]
    worst = float(rate.max())
    if worst >= 0:
        i = int(np.argmax(rate))
        return CertificateReport(False, f"V increases along f at {x[i].tolist()} (dV/dt ≈ {worst:.3g})", len(x), worst)
    return CertificateReport(True, "ok", len(x), worst)
