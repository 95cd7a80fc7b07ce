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
* One state (the control loop) has its own path, which counts numpy calls: the FCNN and the
  ICNN run side by side as one block-diagonal product per layer (when they have the same depth),
  each layer's activations written into one buffer, the biases of the FCNN's later layers
  carried by the first product, the smooth ReLU in three ufuncs (the first product also yields
  2u, and σ₁(u) = s (2u − s) / 2 with the 1/2 folded into the next weights), and the scalar
  tail on Python floats, cheaper than numpy calls on arrays of two elements.
"""

from __future__ import annotations

import math

import numpy as np

#: width of the ramp of the far-field pull, as a fraction of the radius where it starts
RAMP_WIDTH = 0.25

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
        # where the far-field pull starts, physical units (0: everywhere), and its ramp's width
        self.start = float(state["damping_start"]) * scale if "damping_start" in state else 0.0
        self.ramp_width = RAMP_WIDTH * self.start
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
        self.g_pass = (W[-1] / width).tolist()  # g's own passthrough, in units of d
        self.fused = self._fuse(fc, W, b, U, widths, scale, width) if len(fc) - 1 == len(widths) else None

    def _fuse(self, fc, W, b, U, widths, scale, width):
        """The one-state path's matrices: per layer, FCNN and ICNN side by side in one product.

        Layer k's pre-activations are [FCNN (F_k) | ICNN u (I_k) | 2u (I_k, smooth ReLU only)]; the
        first product gives every layer's x-dependent part (and the FCNN's biases, through the
        column of ones), the later layers add [tanh | z] @ blockdiag(w_k, U) to it. For the
        smooth ReLU the buffer holds z' = 2σ₁(u), so the weights that read it are halved.
        """
        dim = W.shape[1]
        dup, half = (2, 0.5) if self.smooth else (1, 1.0)
        fw = [w.shape[0] for w, _ in fc[:-1]]
        pass_W, pass_b = W[:-1] / width, b[:-1] / width
        blocks, mixes, stages = [], [], []
        start = lo = 0
        for k, (f, i) in enumerate(zip(fw, widths)):
            w_x = fc[0][0] / scale if k == 0 else np.zeros((f, dim))
            copies = range(1, dup + 1)
            rows = np.vstack([w_x, *[m * pass_W[lo : lo + i] for m in copies]])
            bias = np.concatenate([fc[k][1], *[m * pass_b[lo : lo + i] for m in copies]])
            blocks.append(np.hstack([rows, bias[:, None]]))
            if k:
                mix = np.zeros((fw[k - 1] + widths[k - 1], f + dup * i))
                mix[: fw[k - 1], :f] = fc[k][0].T
                mix[fw[k - 1] :, f:] = half * np.hstack([m * U[k - 1].T for m in copies])
                mixes.append(np.ascontiguousarray(mix))
            # where this layer sits in the first product, and its FCNN, u and 2u (u for ReLU) parts
            stages.append((slice(start, start + f + dup * i), f, slice(0, f), slice(f, f + i),
                           slice(f + (dup - 1) * i, f + dup * i), f + i))
            start += f + dup * i
            lo += i
        # feature-major (one column per state): every layer's slices are contiguous rows
        first = np.ascontiguousarray(np.vstack(blocks))  # (Σ layers, dim + 1)
        out = np.zeros((dim + 1, fw[-1] + widths[-1]))
        out[:dim, : fw[-1]] = fc[-1][0] * scale
        out[dim, fw[-1] :] = half * U[-1][0]
        self.U_back = [np.ascontiguousarray(u.T) for u in U[:-1]]
        self.W_back_T = np.ascontiguousarray(self.W_back.T)
        template = np.zeros((dim + 1, 2))
        template[dim] = 1.0
        return template, first, [None, *(np.ascontiguousarray(m.T) for m in mixes)], stages, out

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
        if self.damping and self.start:
            t = _clip((np.sqrt(np.einsum("ij,ij->i", x, x)) - self.start) / self.ramp_width, 0.0, 1.0)
            fhat -= (self.damping * t * t * (3.0 - 2.0 * t))[:, None] * x
        elif self.damping:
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
        if len(x) == 1 and self.fused is not None:
            return self._one(x)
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

    def _one(self, x: np.ndarray) -> np.ndarray:
        """f at one state (1, dim) through the fused matrices; the goal rides along as row 2, as in ``_body``."""
        xs = x[0].tolist()
        if not any(xs):
            return np.zeros_like(x)
        template, first, mixes, stages, out = self.fused
        xa = template.copy()
        xa[: self.dim, :1] = x.T
        pre = first.dot(xa)
        smooth = self.smooth
        slopes = []
        acts = None
        for mix, (block, nf, f_sl, u_sl, v_sl, width) in zip(mixes, stages):
            if mix is None:
                p = pre[block]
            else:
                p = mix.dot(acts)
                p += pre[block]
            acts = np.empty((width, 2))
            np.tanh(p[f_sl], acts[:nf])
            z = acts[nf:]
            u = p[u_sl]
            if smooth:
                s = _clip(u, 0.0, 1.0)
                np.subtract(p[v_sl], s, z)
                z *= s
            else:
                np.maximum(u, 0.0, out=z)
                s = u > 0.0
            slopes.append(s[:, 0])
        *h, (g_x, g_0) = out.dot(acts).tolist()
        # ∂g/∂(pre-activations), backwards, with the unhalved U: the slopes are σ₁' itself
        delta = slopes[-1] * self.u_out
        deltas = [delta]
        for k in range(len(self.U_back) - 1, -1, -1):
            delta = self.U_back[k].dot(delta)
            delta *= slopes[k]
            deltas.append(delta)
        stacked = deltas[0] if len(deltas) == 1 else np.concatenate(deltas[::-1])
        grad = self.W_back_T.dot(stacked).tolist()
        dg = g_x - g_0
        for xi, wi in zip(xs, self.g_pass):
            dg += wi * xi
        if smooth:
            ds = 0.0 if dg <= 0.0 else (dg if dg < 1.0 else 1.0)
            sig = ds * (dg - 0.5 * ds)
        else:
            ds = 1.0 if dg > 0.0 else 0.0
            sig = dg * ds
        nx = 0.0
        for xi in xs:
            nx += xi * xi
        kappa = self.damping
        if kappa and self.start:
            t = (math.sqrt(nx) - self.start) / self.ramp_width
            kappa = 0.0 if t <= 0.0 else (kappa if t >= 1.0 else kappa * t * t * (3.0 - 2.0 * t))
        eps2 = 2.0 * self.eps
        dot = norm2 = 0.0
        fs, gv = [], []
        for xi, (hx, h0), gi, wi in zip(xs, h, grad, self.w_out_list):
            fi = hx - h0 - kappa * xi
            gi = ds * (gi + wi) + eps2 * xi
            fs.append(fi)
            gv.append(gi)
            dot += gi * fi
            norm2 += gi * gi
        viol = dot + self.alpha * (self.width * sig + self.eps * nx)
        if viol > 0.0 and norm2 > 0.0:
            c = viol / norm2
            fs = [fi - c * gi for fi, gi in zip(fs, gv)]
        return np.array([fs])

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
