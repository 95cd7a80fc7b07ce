"""Stability by construction: A_k + A_kᵀ ≺ 0 whatever the parameters, and what follows from it."""

import numpy as np
import pytest
import torch

from dsbench import lasa, rollout
from dsbench.data import demo_set
from dsbench.stability import check_certificate, sample_box
from dsbench_seds.learner import SEDS
from dsbench_seds.stable_gmm import Parameterisation


def small_shape(name: str, step: int = 20):
    """One LASA shape with every ``step``-th sample (the goal sample kept), for fast fits."""
    full = lasa.load_shape(name)
    raw = []
    for d in full:
        idx = np.unique(np.r_[np.arange(0, len(d), step), len(d) - 1])
        raw.append((d.t[idx], d.x[idx], d.xd[idx]))
    return demo_set(f"{name}/every{step}", raw, goal=[0.0, 0.0], units=full.units), full


@pytest.mark.parametrize("seed", range(5))
def test_random_parameters_are_admissible(seed):
    param = Parameterisation(4, 3, margin=1e-3, reg=1e-6)
    theta = torch.from_numpy(np.random.default_rng(seed).normal(scale=3.0, size=param.size))
    m = param.mixture(theta.numpy())
    assert np.linalg.eigvalsh(m.A + m.A.transpose(0, 2, 1)).max() <= -2e-3 * (1 - 1e-9)
    assert np.linalg.eigvalsh(m.covs).min() > 0 and np.linalg.eigvalsh(m.cond_covs).min() > 0
    assert np.isclose(m.priors.sum(), 1) and np.all(m.priors > 0)


FITS = [("GShape", 0, "mse", "dynamics"), ("Sshape", 1, "mse", "dynamics"), ("Worm", 2, "likelihood", "dynamics"),
        ("Angle", 0, "mse", "all"), ("PShape", 3, "likelihood", "all")]


@pytest.mark.parametrize("shape,seed,objective,optimise", FITS)
def test_trained_model_is_stable(shape, seed, objective, optimise):
    demos, full = small_shape(shape)
    learner = SEDS(n_components=5, objective=objective, optimise=optimise, max_iter=100, seed=seed,
                   subsample=1, verbose=False).fit(demos)
    sym = learner.A_ + learner.A_.transpose(0, 2, 1)
    assert np.linalg.eigvalsh(sym).max() < 0, f"{shape}: some A_k + A_kᵀ is not negative definite"
    report = check_certificate(learner, full)
    assert report.ok, report.reason
    if optimise == "all":
        return  # stable too, but its contraction far from the demos can be slow (see README)

    # 1,000 random starts over 3x the demos' bounding box reach the goal within 5x a demo's duration
    starts = sample_box(full, 1000, scale=3.0, seed=seed)
    dt = np.mean([np.mean(np.diff(d.t)) for d in full])
    ends = rollout.extended(learner.predict, starts, np.full(len(starts), dt), 5 * len(full.demos[0]))
    dist = np.linalg.norm(ends, axis=1)
    assert np.all(dist <= 0.01 * full.workspace_size), \
        f"{shape}: {np.sum(dist > 0.01 * full.workspace_size)} of 1000 starts did not converge (worst {dist.max():.3g} mm)"
