"""The query path: the trained IL2S policy as plain numpy, in the data's units.

The robot calls ``predict`` on one state at 500 Hz, and each numpy call costs about a
microsecond whatever its size, so this module is written to make few calls: the weights are
rearranged once, when a model is fitted or loaded, and a query is a short run of products.

* One product gives every term that is affine in x: the FCNN's first pre-activation and all the
  ICNN's passthrough terms W_i x + b_i (a column of ones carries the biases).
* The goal rides along as one more row, so g(0) and h(0) come out of the same products as g(x)
  and h(x): recomputed on every call, never cached.
* The output bias of h cancels in f̂ = h(x) − h(0) and is dropped.
* The normalisation's length scale is folded into the weights on the way in and out;
  V(x) = V_n(x / scale) and the projection formula are the same in either coordinate system.
* The ICNN runs on pre-activations divided by the smoothing width d: σ(d u) = d σ₁(u) with σ₁
  the smooth ReLU of width 1 (and ReLU likewise), so an activation is s = clip(u, 0, 1),
  σ₁ = s (u − s/2), σ₁' = s: four ufuncs, no division.
* For one state the last few scalar steps run on Python floats, cheaper than numpy calls on
  arrays of two elements.
"""

from __future__ import annotations

import numpy as np

# the ufunc behind np.clip: np.clip's Python wrapper costs several times the operation itself
_clip = np.clip if not hasattr(np, "_core") else getattr(np._core.umath, "clip", np.clip)


class QueryPath:
    """f, f̂, V and ∇V of a trained model; ``state`` as in ``IL2S.state_dict`` (normalised units)."""

    def __init__(self, state: dict[str, np.ndarray], *, alpha: float, eps: float, d: float, kind: str,
                 damping: float = 0.0):
        scale = float(state["scale"])
        fc = [(np.asarray(state[f"fc{i}_w"], float), np.asarray(state[f"fc{i}_b"], float))
              for i in range(int(state["fc_layers"]))]
        widths = [int(w) for w in state["icnn_widths"]]
        W = np.asarray(state["icnn_W"], float) / scale  # passthrough weights acting on physical x
        b = np.asarray(state["icnn_b"], float)
        U = [np.asarray(state[f"icnn_U{i}"], float) for i in range(len(widths))]
        dim = W.shape[1]

        self.smooth = kind == "smooth_relu"
        width = float(d) if self.smooth else 1.0  # ReLU is positively homogeneous: nothing to fold
        self.width = width
        self.dim = dim
        self.alpha = float(alpha)
        self.damping = float(damping)
        self.eps = float(eps) / scale ** 2

        w0, b0 = fc[0]
        first = np.vstack([np.hstack([w0.T / scale, W.T / width]), np.concatenate([b0, b / width])])
        self.first = np.ascontiguousarray(first)  # (dim + 1, F1 + Σ widths + 1)
        self.n_fc1 = w0.shape[0]
        self.fc_hidden = [(np.ascontiguousarray(w.T), b_.copy()) for w, b_ in fc[1:-1]]
        self.fc_out = np.ascontiguousarray(fc[-1][0].T * scale)
        edges = self.n_fc1 + np.cumsum([0, *widths])
        self.ic_slices = [slice(int(lo), int(hi)) for lo, hi in zip(edges[:-1], edges[1:])]
        self.U_T = [np.ascontiguousarray(u.T) for u in U[:-1]]
        self.U = [np.ascontiguousarray(u) for u in U[:-1]]
        self.u_out = U[-1][0].copy()
        self.W_back = np.ascontiguousarray(W[:-1])  # hidden layers' passthrough rows, in layer order
        self.w_out = W[-1].copy()
        self.w_out_list = self.w_out.tolist()
        self.template = np.zeros((2, dim + 1))
        self.template[:, dim] = 1.0

    # -- shared body ------------------------------------------------------------------------
    def _act(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.smooth:
            s = _clip(u, 0.0, 1.0)
            z = s * 0.5
            np.subtract(u, z, out=z)
            z *= s
            return z, s
        return np.maximum(u, 0.0), (u > 0.0).astype(float)

    def _augment(self, x: np.ndarray) -> np.ndarray:
        if len(x) == 1:
            xa = self.template.copy()
            xa[0, : self.dim] = x[0]
            return xa
        xa = np.empty((len(x) + 1, self.dim + 1))
        xa[:-1, : self.dim] = x
        xa[-1, : self.dim] = 0.0
        xa[:, self.dim] = 1.0
        return xa

    def _body(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """f̂ (n, dim), g(x) − g(0) in units of d (n,), and ∇g without its last passthrough term."""
        A = self._augment(x) @ self.first
        a = np.tanh(A[:, : self.n_fc1])
        for w, b in self.fc_hidden:
            a = a @ w
            a += b
            np.tanh(a, out=a)
        h = a @ self.fc_out
        fhat = h[:-1]
        fhat -= h[-1]
        if self.damping:
            fhat -= self.damping * x

        z, s = self._act(A[:, self.ic_slices[0]])
        slopes = [s]
        for u_t, sl in zip(self.U_T, self.ic_slices[1:]):
            pre = z @ u_t
            pre += A[:, sl]
            z, s = self._act(pre)
            slopes.append(s)
        g = z @ self.u_out
        g += A[:, -1]
        dg = g[:-1]
        dg -= g[-1]

        # ∂g/∂(pre-activations), layer by layer backwards; the forward's factor d cancels here
        delta = slopes[-1][:-1] * self.u_out
        deltas = [delta]
        for k in range(len(self.U) - 1, -1, -1):
            delta = delta @ self.U[k]
            delta *= slopes[k][:-1]
            deltas.append(delta)
        stacked = deltas[0] if len(deltas) == 1 else np.concatenate(deltas[::-1], axis=1)
        return fhat, dg, stacked @ self.W_back

    def _finish(self, x, fhat, dg, grad):
        """V, ∇V and the correction coefficient, vectorised."""
        if self.smooth:
            ds = _clip(dg, 0.0, 1.0)
            V = ds * (dg - 0.5 * ds)
        else:
            V = np.maximum(dg, 0.0)
            ds = (dg > 0.0).astype(float)
        V *= self.width
        V += self.eps * np.einsum("ij,ij->i", x, x)
        grad += self.w_out
        grad *= ds[:, None]
        grad += (2.0 * self.eps) * x
        viol = np.einsum("ij,ij->i", grad, fhat)
        viol += self.alpha * V
        np.maximum(viol, 0.0, out=viol)
        norm2 = np.einsum("ij,ij->i", grad, grad)
        # ∇V vanishes only at the goal, where f̂ = 0 as well: no correction there, and no 0/0
        coef = np.divide(viol, norm2, out=np.zeros_like(viol), where=norm2 > 0.0)
        return V, grad, coef

    # -- queries ----------------------------------------------------------------------------
    def predict(self, x: np.ndarray) -> np.ndarray:
        fhat, dg, grad = self._body(x)
        if len(x) == 1:
            return self._single(x, fhat, float(dg[0]), grad)
        _, grad_v, coef = self._finish(x, fhat, dg, grad)
        grad_v *= coef[:, None]
        fhat -= grad_v
        # f(0) = h(0) − h(0) = 0 in exact arithmetic, but BLAS may round the goal's row and a
        # query row at the goal differently in a batch: the goal stays an exact equilibrium
        at_goal = ~x.any(axis=1)
        if at_goal.any():
            fhat[at_goal] = 0.0
        return fhat

    def _single(self, x, fhat, dg, grad) -> np.ndarray:
        """The scalar tail of ``_finish`` and the projection for one state, on Python floats."""
        if self.smooth:
            ds = 0.0 if dg <= 0.0 else (dg if dg < 1.0 else 1.0)
            sig = ds * (dg - 0.5 * ds)
        else:
            ds = 1.0 if dg > 0.0 else 0.0
            sig = dg * ds
        xs = x[0].tolist()
        if not any(xs):
            return np.zeros_like(x)
        fs = fhat[0].tolist()
        eps2 = 2.0 * self.eps
        nx = dot = norm2 = 0.0
        gv = []
        for xi, fi, gi, wi in zip(xs, fs, grad[0].tolist(), self.w_out_list):
            gi = ds * (gi + wi) + eps2 * xi
            gv.append(gi)
            nx += xi * xi
            dot += gi * fi
            norm2 += gi * gi
        viol = dot + self.alpha * (self.width * sig + self.eps * nx)
        if viol > 0.0 and norm2 > 0.0:
            c = viol / norm2
            return np.array([[fi - c * gi for fi, gi in zip(fs, gv)]])
        return fhat

    def parts(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """f̂, V, ∇V, the correction coefficient and f at the rows of x (physical units)."""
        fhat, dg, grad = self._body(x)
        V, grad_v, coef = self._finish(x, fhat, dg, grad)
        return {"nominal": fhat, "V": V, "grad_V": grad_v, "coef": coef, "f": fhat - coef[:, None] * grad_v}

    def lyapunov(self, x: np.ndarray) -> np.ndarray:
        return self.parts(x)["V"]
