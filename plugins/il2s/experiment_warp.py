"""Experiment: IL2S with a warped Lyapunov function V(x) = W(φ(x)), φ a learned diffeomorphism.

    python plugins/il2s/experiment_warp.py [--shapes NShape,Sine] [--seeds 0,1,2] [--layers 4] [--width 16]
                                           [--results results/lasa] [--json out.json]

Why: V = σ(g₀(x)) + ε‖x‖² with g input-convex has convex sublevel sets, and a demo whose distance
to the goal, measured by any convex function, does not fall steadily (lasa/NShape, Multi_Models_3,
Sine, Sshape) must be bent by the projection; those shapes are where IL2S is worst against the
other learners (issue 19). Here the same V is built in warped coordinates y = φ(x):

    V(x) = σ(g₀(y)) + ε‖y − y₀‖²,   y₀ = φ(0),   g₀(y) = g(y) − g(y₀) − ∇g(y₀)ᵀ(y − y₀)  ("tangent")
    ∇V(x) = J_φ(x)ᵀ (σ'(g₀) ∇g₀(y) + 2ε(y − y₀))

φ is a stack of affine coupling layers (``layers``): half the coordinates (alternating) pass
through, the others become x_b·exp(s(x_a)) + t(x_a), s = ``bound``·tanh(·) and t from a tanh MLP
of ``width`` units. Each layer is a bijection of Rⁿ with a triangular Jacobian of positive
diagonal, so φ is a diffeomorphism and, with s bounded, proper. V is then positive definite
with its only critical point at the goal (convexity gives (∇g₀(y))ᵀ(y − y₀) ≥ 0, so the bracket
is non-zero for y ≠ y₀, and J_φ is invertible), and the closed-form projection keeps
V̇ ≤ −αV − βε‖x‖² everywhere: the certificate is unchanged. The MLPs' output layers start at
zero, so φ starts as the identity and a fit starts where the plugin's does.

How it runs: ``WarpedIL2S`` is the plugin's learner (same defaults, candidates and selection)
with its networks and model export swapped for the warped ones during ``fit``, and a compiled
query path (the plugin's FCNN and ICNN kernels plus the warp's forward pass and vector-Jacobian
product) for the selection's rollouts and the evaluation. It is an experiment, not an option of
the plugin: model files do not store φ for ``IL2S.load``. The default IL2S rows it is compared
with come from a results store (``--results``; ``dsbench run -c leaderboards/lasa-all.toml``).
Measured figures: the plugin's README, "A warped V (experiment)".
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import time

import numba
import numpy as np
import torch
from torch import nn

from dsbench.evaluation import EVALUATORS, Evaluation
from dsbench.lasa import load_shape
from dsbench_il2s import inference, learner as il2s_learner, networks
# the plugin's compiled pieces and the slots of its parameter vector
from dsbench_il2s.inference import (_ALPHA, _BETA, _D, _DAMPING, _EPS, _SMOOTH, _START, _act, _fcnn, _header, _icnn,
                                    _scratch, _tanh)
from dsbench_il2s.learner import IL2S

#: where the warp's MLPs draw their first-layer weights (the output layers start at zero); the README's figures
#: were made with it
WARP_SEED = 1234


def coupling_masks(dim: int, layers: int) -> list[tuple[list[int], list[int]]]:
    """Per layer (a, b): the coordinates passed through and those transformed, alternating."""
    masks = []
    for layer in range(layers):
        a = [j for j in range(dim) if (j + layer) % 2 == 0]
        b = [j for j in range(dim) if (j + layer) % 2 == 1]
        if not b:  # one coordinate: it is transformed by constants
            a, b = [], a
        masks.append((a, b))
    return masks


class Warp(nn.Module):
    """φ for ``models`` copies side by side (leading axis, as ``networks.py``); forward returns y and what
    ``vjp`` needs to map a gradient with respect to y back to x."""

    def __init__(self, dim: int, models: int, layers: int, width: int, bound: float):
        super().__init__()
        gen = torch.Generator().manual_seed(WARP_SEED)
        self.dim, self.bound = dim, bound
        self.masks = coupling_masks(dim, layers)
        self.W1 = nn.ParameterList(
            nn.Parameter(torch.empty(models, width, len(a)).uniform_(-1, 1, generator=gen) * 2 / math.sqrt(max(1, len(a))))
            for a, _ in self.masks)
        self.b1 = nn.ParameterList(nn.Parameter(torch.empty(models, 1, width).uniform_(-1, 1, generator=gen))
                                   for _ in self.masks)
        self.W2 = nn.ParameterList(nn.Parameter(torch.zeros(models, 2 * len(b), width)) for _, b in self.masks)
        self.b2 = nn.ParameterList(nn.Parameter(torch.zeros(models, 1, 2 * len(b))) for _, b in self.masks)

    def forward(self, x):
        saved, y = [], x
        for (a, b), W1, b1, W2, b2 in zip(self.masks, self.W1, self.b1, self.W2, self.b2):
            xa, xb = y[..., a], y[..., b]
            h = torch.tanh(torch.baddbmm(b1, xa, W1.transpose(1, 2)))
            o = torch.baddbmm(b2, h, W2.transpose(1, 2))
            th = torch.tanh(o[..., : len(b)])
            es = torch.exp(self.bound * th)
            saved.append((xb, h, es, self.bound * (1 - th * th)))
            y = self._assemble(a, xa, b, xb * es + o[..., len(b):])
        return y, saved

    def vjp(self, gy, saved):
        """J_φᵀ gy, layer by layer backwards."""
        for ((a, b), W1, W2), (xb, h, es, ds) in zip(reversed(list(zip(self.masks, self.W1, self.W2))),
                                                      reversed(saved)):
            gb = gy[..., b]
            q = torch.cat([gb * xb * es * ds, gb], -1)  # with respect to the MLP's output (s, t)
            ga = gy[..., a] + torch.bmm(torch.bmm(q, W2) * (1 - h * h), W1)
            gy = self._assemble(a, ga, b, gb * es)
        return gy

    def _assemble(self, a, va, b, vb):
        """The coordinates a from va and b from vb, in their places."""
        parts = [None] * self.dim
        for i, j in enumerate(a):
            parts[j] = va[..., i]
        for i, j in enumerate(b):
            parts[j] = vb[..., i]
        return torch.stack(parts, -1)


class WarpedDynamics(networks.StableDynamics):
    """``networks.StableDynamics`` with V built on φ(x) (the module docstring's formula); ``warp``: layers,
    width and bound of φ. The plugin builds it through ``functools.partial`` with ``warp`` bound."""

    def __init__(self, dim, fcnn_widths, icnn_widths, *, warp: dict, **kw):
        super().__init__(dim, fcnn_widths, icnn_widths, **kw)
        self.warp = Warp(dim, len(self.anchors), **warp)

    def lyapunov(self, x, xa=None):
        xa = self._with_goal(x) if xa is None else xa
        ya, saved = self.warp(xa)
        g, grad_g = self.icnn(ya, self.kind, self.d)
        dy = ya[:, :-1] - ya[:, -1:]
        grad0 = self.tangent[..., None] * grad_g[:, -1:]
        g0 = g[:, :-1] - g[:, -1:] - (dy * grad0).sum(-1)
        s, ds = networks.activation(g0, self.kind, self.d)
        V = s + self.eps * (dy * dy).sum(-1)
        gy = ds[..., None] * (grad_g[:, :-1] - grad0) + 2.0 * self.eps * dy
        gy = torch.cat([gy, torch.zeros_like(gy[:, :1])], 1)  # the goal's row adds nothing
        return V, self.warp.vjp(gy, saved)[:, :-1]


def export(model, k: int, scale) -> dict[str, np.ndarray]:
    state = _PLAIN_EXPORT(model, k, scale)
    for name, p in model.warp.named_parameters():
        state[f"warp_{name}"] = p[k].detach().double().numpy().copy()
    return state


_PLAIN_EXPORT = il2s_learner._export

# -- the compiled query path ---------------------------------------------------------------------
# not cached: numba's cache records the module a kernel was compiled in, and this file is run as a script and
# loaded by path (the tests), under other names each time; a cached entry of one broke the other
_JIT = dict(cache=False, fastmath={"reassoc", "contract"})


@numba.njit(**_JIT)
def _layer(wtheta, wlay, layer, width):
    """Layer ``layer``'s masks and weights: a, b, W1 (width, |a|), b1, W2 (2|b|, width), b2."""
    lp, pos = 2, 0
    for _ in range(layer):
        na, nb = wlay[lp], wlay[lp + 1]
        pos += width * na + width + 2 * nb * width + 2 * nb
        lp += 2 + na + nb
    na, nb = wlay[lp], wlay[lp + 1]
    a, b = wlay[lp + 2: lp + 2 + na], wlay[lp + 2 + na: lp + 2 + na + nb]
    W1 = wtheta[pos: pos + width * na].reshape((width, na))
    pos += width * na
    b1 = wtheta[pos: pos + width]
    pos += width
    W2 = wtheta[pos: pos + 2 * nb * width].reshape((2 * nb, width))
    return a, b, W1, b1, W2, wtheta[pos + 2 * nb * width: pos + 2 * nb * width + 2 * nb]


@numba.njit(**_JIT)
def _warp_forward(xn, wtheta, wlay, bound, y, cache):
    """y = φ(xn); ``cache`` keeps per layer x_b, the hidden units, exp(s) and s' for ``_warp_vjp``."""
    dim, layers, width = xn.shape[0], wlay[0], wlay[1]
    stride = 3 * dim + width
    for j in range(dim):
        y[j] = xn[j]
    for layer in range(layers):
        a, b, W1, b1, W2, b2 = _layer(wtheta, wlay, layer, width)
        c = cache[layer * stride: (layer + 1) * stride]
        xb, h, es, ds = c[:dim], c[dim: dim + width], c[dim + width: 2 * dim + width], c[2 * dim + width:]
        for o in range(width):
            acc = b1[o]
            for i in range(a.shape[0]):
                acc += W1[o, i] * y[a[i]]
            h[o] = _tanh(acc)
        nb = b.shape[0]
        for i in range(nb):
            raw, t = b2[i], b2[nb + i]
            for o in range(width):
                raw += W2[i, o] * h[o]
                t += W2[nb + i, o] * h[o]
            th = _tanh(raw)
            es[i] = math.exp(bound * th)
            ds[i] = bound * (1.0 - th * th)
            xb[i] = y[b[i]]
            y[b[i]] = xb[i] * es[i] + t


@numba.njit(**_JIT)
def _warp_vjp(g, wtheta, wlay, cache, q, r):
    """g ← J_φᵀ g in place (g with respect to y in, with respect to x out); q (2 dim), r (width): scratch."""
    dim, layers, width = g.shape[0], wlay[0], wlay[1]
    stride = 3 * dim + width
    for layer in range(layers - 1, -1, -1):
        a, b, W1, _, W2, _ = _layer(wtheta, wlay, layer, width)
        c = cache[layer * stride: (layer + 1) * stride]
        xb, h, es, ds = c[:dim], c[dim: dim + width], c[dim + width: 2 * dim + width], c[2 * dim + width:]
        nb = b.shape[0]
        for i in range(nb):
            q[i] = g[b[i]] * xb[i] * es[i] * ds[i]
            q[nb + i] = g[b[i]]
        for o in range(width):
            acc = 0.0
            for i in range(2 * nb):
                acc += q[i] * W2[i, o]
            r[o] = acc * (1.0 - h[o] * h[o])
        for i in range(a.shape[0]):
            acc = 0.0
            for o in range(width):
                acc += r[o] * W1[o, i]
            g[a[i]] += acc
        for i in range(nb):
            g[b[i]] *= es[i]


@numba.njit(**_JIT)
def _warp_goal(theta, layout, work, wtheta, wlay, bound, cache, goal, tangent):
    """h(0), ∇g(y₀) (0 under "value"), g(y₀) and y₀ = φ(0) into ``goal``."""
    dim = layout[inference._DIM]
    a, b, z, s, delta = _scratch(work, layout)
    zero = np.zeros(dim)
    _fcnn(zero, theta, layout, a, b, goal[:dim])
    y0 = goal[2 * dim + 1: 3 * dim + 1]
    _warp_forward(zero, wtheta, wlay, bound, y0, cache)
    g0 = _icnn(y0, theta, layout, theta[_D], theta[_SMOOTH] > 0.0, goal[dim: 2 * dim], z, s, delta)
    if not tangent:
        goal[dim: 2 * dim] = 0.0
    goal[2 * dim] = g0


@numba.njit(**_JIT)
def _warp_predict(x, theta, layout, work, wtheta, wlay, bound, cache, q, r, goal, f):
    """f at the rows of x (data units in and out), the plugin's ``_row`` with V on φ(x)."""
    dim = layout[inference._DIM]
    p, _, scale = _header(theta, dim)
    alpha, eps, d, damping, start, beta = p[_ALPHA], p[_EPS], p[_D], p[_DAMPING], p[_START], p[_BETA]
    smooth = p[_SMOOTH] > 0.0
    a, b, z, s, delta = _scratch(work, layout)
    rest = work[work.shape[0] - 5 * dim:]
    xn, h, grad, y, gy = rest[:dim], rest[dim: 2 * dim], rest[2 * dim: 3 * dim], rest[3 * dim: 4 * dim], rest[4 * dim:]
    h0, grad0, g0, y0 = goal[:dim], goal[dim: 2 * dim], goal[2 * dim], goal[2 * dim + 1: 3 * dim + 1]
    for row in range(x.shape[0]):
        nx = 0.0
        at_goal = True
        for j in range(dim):
            xn[j] = x[row, j] / scale[j]
            nx += xn[j] * xn[j]
            at_goal = at_goal and x[row, j] == 0.0
        if at_goal:
            for j in range(dim):
                f[row, j] = 0.0
            continue
        _fcnn(xn, theta, layout, a, b, h)
        _warp_forward(xn, wtheta, wlay, bound, y, cache)
        g = _icnn(y, theta, layout, d, smooth, grad, z, s, delta)
        u, ny = g - g0, 0.0
        for j in range(dim):
            u -= grad0[j] * (y[j] - y0[j])
            ny += (y[j] - y0[j]) ** 2
        sig, dsig = _act(u, d, 1.0 / d, smooth)
        for j in range(dim):
            gy[j] = dsig * (grad[j] - grad0[j]) + 2.0 * eps * (y[j] - y0[j])
        _warp_vjp(gy, wtheta, wlay, cache, q, r)
        kappa = damping
        if damping != 0.0 and start > 0.0:
            t = min(max((math.sqrt(nx) - start) / (inference.RAMP_WIDTH * start), 0.0), 1.0)
            kappa = damping * t * t * (3.0 - 2.0 * t)
        dot = norm2 = 0.0
        for j in range(dim):
            h[j] = h[j] - h0[j] - kappa * xn[j]
            dot += gy[j] * h[j]
            norm2 += gy[j] * gy[j]
        c = max(dot + alpha * (sig + eps * ny) + beta * eps * nx, 0.0) / norm2 if norm2 > 0.0 else 0.0
        for j in range(dim):
            f[row, j] = (h[j] - c * gy[j]) * scale[j]


class WarpedPath:
    """``predict`` of a warped model state (normalised units, as ``inference.QueryPath``)."""

    def __init__(self, state, warp: dict, **kw):
        self.plain = inference.QueryPath(state, **kw)  # packs the FCNN and ICNN, and the parameter vector
        dim, layers, width = self.plain.dim, warp["layers"], warp["width"]
        parts, lay = [], [layers, width]
        for layer, (a, b) in enumerate(coupling_masks(dim, layers)):
            parts += [state[f"warp_{n}.{layer}"].ravel() for n in ("W1", "b1", "W2", "b2")]
            lay += [len(a), len(b), *a, *b]
        self.wtheta = np.ascontiguousarray(np.concatenate(parts), dtype=float)
        self.wlay = np.array(lay, np.int64)
        self.bound = float(warp["bound"])
        self.cache = np.zeros(layers * (3 * dim + width))
        self.q, self.r = np.zeros(2 * dim), np.zeros(width)
        self.goal = np.zeros(3 * dim + 1)
        _warp_goal(self.plain.theta, self.plain.layout, self.plain.work, self.wtheta, self.wlay, self.bound,
                   self.cache, self.goal, kw.get("anchor", "tangent") == "tangent")

    def predict(self, x):
        x = np.ascontiguousarray(x, dtype=float)
        f = np.empty_like(x)
        _warp_predict(x, self.plain.theta, self.plain.layout, self.plain.work, self.wtheta, self.wlay, self.bound,
                      self.cache, self.q, self.r, self.goal, f)
        return f


class WarpedIL2S(IL2S):
    """IL2S (same parameters and selection) with V on φ(x); ``warp``: layers, width, bound of φ."""

    def __init__(self, *, warp: dict | None = None, **params):
        super().__init__(**params)
        self.warp = {"layers": 4, "width": 16, "bound": 1.0, **(warp or {})}

    def fit(self, demos):
        with self._warped():
            return super().fit(demos)

    @contextlib.contextmanager
    def _warped(self):
        # the plugin builds its networks and exports its snapshots through these two names
        saved = networks.StableDynamics, il2s_learner._export
        networks.StableDynamics, il2s_learner._export = functools.partial(WarpedDynamics, warp=self.warp), export
        try:
            yield
        finally:
            networks.StableDynamics, il2s_learner._export = saved

    def _query_path(self, state):
        return WarpedPath(state, self.warp, alpha=self._rate(state), eps=self.eps, d=self.d, kind=self.activation,
                          damping=self.damping, anchor=il2s_learner._anchor(state))


def _default_rows(results: str | None) -> dict:
    """{(shape, seed): DTW} of the default IL2S in a results store, if there is one."""
    if not results:
        return {}
    from dsbench.results import ResultsStore

    df = ResultsStore(results).load()
    df = df[(df["learner"] == "il2s") & (df["params"] == "{}") & (df["protocol"] == "v2")]
    return {(d.removeprefix("lasa/"), int(s)): float(v) for d, s, v in zip(df["dataset"], df["seed"], df["dtw"])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shapes", default="NShape,Multi_Models_3,Sine,Sshape,Worm,Zshape,Angle,CShape,GShape,PShape")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--layers", type=int, default=4)
    parser.add_argument("--width", type=int, default=16)
    parser.add_argument("--bound", type=float, default=1.0)
    parser.add_argument("--results", default="results/lasa", help="a store with the default IL2S rows to compare")
    parser.add_argument("--json", help="also write the rows to this file")
    args = parser.parse_args()
    WarpedIL2S.warm_up()
    default = _default_rows(args.results)
    rows = []
    for shape in args.shapes.split(","):
        demos = load_shape(shape)
        for seed in (int(s) for s in args.seeds.split(",")):
            model = WarpedIL2S(seed=seed, warp={"layers": args.layers, "width": args.width, "bound": args.bound})
            start = time.perf_counter()
            model.fit(demos)
            fit_s = time.perf_counter() - start
            ev = Evaluation(model, demos, seed=seed).run({k: EVALUATORS[k] for k in ("dtw", "convergence")})
            row = {"shape": shape, "seed": seed, "dtw": ev["dtw"]["mean"], "convergence": ev["convergence"]["mean"],
                   "fit_s": fit_s, "default_dtw": default.get((shape, seed), float("nan"))}
            rows.append(row)
            print(f"{shape:15} seed {seed}: DTW {row['dtw']:6.1f} mm (default IL2S {row['default_dtw']:6.1f}), "
                  f"convergence {row['convergence']:.3f}, fit {fit_s:5.1f} s", flush=True)
    dtw, base = np.array([r["dtw"] for r in rows]), np.array([r["default_dtw"] for r in rows])
    print(f"mean DTW {dtw.mean():.1f} mm (default IL2S {np.nanmean(base):.1f}); lower in {int((dtw < base).sum())} of "
          f"{len(rows)}; median fit {np.median([r['fit_s'] for r in rows]):.1f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"warp": vars(args), "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
