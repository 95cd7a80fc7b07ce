"""IL2S: imitation learning with inherent Lyapunov stability (Manek & Kolter's projection, made exact).

A nominal FCNN f̂ and a Lyapunov function V built on an input-convex network g are trained
jointly, end to end through the closed-form projection

    f(x) = f̂(x) − ∇V(x) · ReLU(∇V(x)ᵀ f̂(x) + α V(x)) / ‖∇V(x)‖²,
    V(x) = σ(g(x) − g(0) − ∇g(0)ᵀx) + ε ‖x‖²,

so that V̇ = ∇Vᵀf ≤ −αV everywhere and every fitted model converges exponentially to the goal.
Unlike the public reference code, g(0) is evaluated with the current weights on every call
(a stale g(0) makes V(0) ≠ 0) and f̂(x) = h(x) − h(0), so the goal is an exact equilibrium; and g
is anchored at the goal by its tangent plane, not only its value, so V has no flat region
around the goal (``anchor``).
"""

from __future__ import annotations

import numpy as np

from dsbench.learner import Learner

from dsbench_il2s.inference import ANCHORS, QueryPath

#: epochs each anchor trains before ``anchor="auto"`` keeps the one with the lower loss
SELECT_EPOCHS = 300


class IL2S(Learner):
    """Stable DS policy: FCNN dynamics projected onto the decrease condition of an ICNN Lyapunov function.

    Hyperparameters (all keyword-only):

    alpha         decay rate α of the certificate V̇ ≤ −αV, in 1 / (the data's time unit)
    eps           weight ε of the quadratic term of V, in normalised coordinates (states / scale)
    d             width of the smooth ReLU's quadratic segment (normalised units of g)
    damping       κ of the far-field pull −κρ(‖x‖)x in f̂, in 1 / (time unit): it points home where h
                  has no data
    damping_radius  where the pull starts, as a multiple of the demos' largest distance to the goal
                  (ρ = 0 inside, a C¹ ramp over the next 25 %, 1 beyond); 0: everywhere
    fcnn_widths   hidden widths of the nominal FCNN (tanh)
    icnn_widths   hidden widths of the ICNN g
    activation    "smooth_relu" (C¹, the method) or "relu" (the paper's ablation: V not C¹)
    anchor        how g is anchored at the goal: "tangent" (g(x) − g(0) − ∇g(0)ᵀx, minimum at the
                  goal), "value" (g(x) − g(0), the paper's; see ``networks.StableDynamics``), or
                  "auto": train both from the same start for SELECT_EPOCHS epochs and continue the
                  one with the lower training loss (each fails on some LASA shapes; ``anchor_`` says
                  which was kept)
    epochs        passes over the (subsampled) demo points
    lr            Adam learning rate at the start; decays by cosine to lr / 100
    batch_size    demo points per Adam step
    subsample     keep every k-th demo sample for training (LASA is sampled far denser than it varies)
    seed          seeds initialisation and mini-batch order: training is deterministic
    """

    name = "il2s"
    certified = True

    def __init__(
        self,
        *,
        alpha: float = 0.5,
        eps: float = 0.01,
        d: float = 0.1,
        damping: float = 0.1,
        damping_radius: float = 0.0,
        fcnn_widths: tuple[int, ...] = (64, 64),
        icnn_widths: tuple[int, ...] = (32, 32),
        activation: str = "smooth_relu",
        anchor: str = "auto",
        epochs: int = 1200,
        lr: float = 3e-3,
        batch_size: int = 256,
        subsample: int = 4,
        seed: int = 0,
    ):
        self.alpha = alpha
        self.eps = eps
        self.d = d
        self.damping = damping
        self.damping_radius = damping_radius
        self.fcnn_widths = fcnn_widths
        self.icnn_widths = icnn_widths
        self.activation = activation
        self.anchor = anchor
        self.epochs = epochs
        self.lr = lr
        self.batch_size = batch_size
        self.subsample = subsample
        self.seed = seed

    # -- training ---------------------------------------------------------------------------
    def fit(self, demos) -> "IL2S":
        import torch
        from tqdm.auto import tqdm

        from dsbench_il2s.networks import StableDynamics

        if self.anchor not in (*ANCHORS, "auto"):
            raise ValueError(f"anchor must be one of {(*ANCHORS, 'auto')}, got {self.anchor!r}")
        x, xd = _training_points(demos, int(self.subsample))
        # one scale for all axes: a uniform scaling keeps the geometry of V and of the projection
        scale = max(float(np.abs(x).max()), 1e-12)
        states, _ = demos.stacked()
        start = float(self.damping_radius) * float(np.sqrt((states * states).sum(1)).max()) / scale
        threads = torch.get_num_threads()
        # these networks are tiny: one thread is as fast, and the result cannot depend on the core count
        torch.set_num_threads(1)
        # some shapes drive gradients into subnormal doubles, which the CPU handles ~100x slower:
        # flushing them to zero made Angle's fit 2.8x faster (and stays deterministic)
        torch.set_flush_denormal(True)
        try:
            X = torch.from_numpy(x / scale)
            Y = torch.from_numpy(xd / scale)
            # a loss of order one whatever the data's speed, so one learning rate fits all sets
            weight = 1.0 / float((Y * Y).sum(1).mean().clamp_min(1e-24))
            epochs = int(self.epochs)

            def training(anchor: str) -> _Training:
                torch.manual_seed(int(self.seed))  # the same initial weights for every anchor
                model = StableDynamics(
                    x.shape[1], _ints(self.fcnn_widths), _ints(self.icnn_widths),
                    alpha=float(self.alpha), eps=float(self.eps), d=float(self.d), kind=self.activation,
                    damping=float(self.damping), damping_start=start, anchor=anchor,
                ).double()
                return _Training(model, X, Y, weight, self)

            runs = [training(a) for a in (ANCHORS if self.anchor == "auto" else (self.anchor,))]
            trial = min(SELECT_EPOCHS, epochs)
            bar = tqdm(total=epochs + (len(runs) - 1) * trial, desc="il2s fit", leave=False, disable=None)
            if len(runs) > 1:
                # the same start and mini-batches for each anchor; the lower training loss goes on
                for run in runs:
                    run.train(trial, bar)
                run = min(runs, key=lambda r: r.recent_loss())
            else:
                run = runs[0]
            run.train(epochs - run.done, bar)
            bar.close()
            model, history = run.model, run.history
        finally:
            torch.set_num_threads(threads)
            torch.set_flush_denormal(False)  # torch's default; it has no getter to restore a caller's choice
        self.loss_history_ = history
        self._set_state({**_export(model, scale), "damping_start": np.array(start),
                         "anchor_tangent": np.array(model.anchor == "tangent")})
        self.dim_ = x.shape[1]
        return self

    # -- queries ----------------------------------------------------------------------------
    def predict(self, x):
        # the control loop's (1, dim) float64 array skips the general input check (a microsecond)
        if type(x) is not np.ndarray or x.shape != self._one_shape or x.dtype != np.float64:
            x = self._check_input(x)
        return self._path.predict(x)

    def lyapunov(self, x):
        """V(x), dimensionless; V(0) = 0, V > 0 elsewhere, V̇ ≤ −αV along predict."""
        x = self._check_input(x)
        return self._path.lyapunov(x)

    def lyapunov_gradient(self, x):
        """∇V(x) in 1 / (the data's length unit)."""
        x = self._check_input(x)
        return self._path.parts(x)["grad_V"]

    def nominal(self, x):
        """The nominal dynamics f̂(x) before the projection, in the data's units."""
        x = self._check_input(x)
        return self._path.parts(x)["nominal"]

    def correction(self, x):
        """(term, norm): what the projection subtracts from f̂ at x, and its length; 0 where V already decreases fast enough."""
        x = self._check_input(x)
        parts = self._path.parts(x)
        term = parts["coef"][:, None] * parts["grad_V"]
        return term, np.linalg.norm(term, axis=1)

    # -- model files ------------------------------------------------------------------------
    def state_dict(self):
        return {**self._state, "loss_history": self.loss_history_}

    def load_state_dict(self, state):
        state = {k: np.asarray(v) for k, v in state.items()}
        self.loss_history_ = state.pop("loss_history")
        self._set_state(state)

    _one_shape = None  # (1, dim) once fitted or loaded: until then every input takes the full check

    def _set_state(self, state: dict[str, np.ndarray]) -> None:
        self._state = state
        #: the anchor the model was trained with ("auto" picks one during fit)
        self.anchor_ = "tangent" if bool(state.get("anchor_tangent", False)) else "value"  # files before 0.3: value
        self._one_shape = (1, np.asarray(state["icnn_W"]).shape[1])
        self._path = QueryPath(state, alpha=self.alpha, eps=self.eps, d=self.d, kind=self.activation,
                               damping=self.damping, anchor=self.anchor_)


class _Training:
    """One model under Adam with a cosine learning-rate decay over the full ``epochs``, resumable."""

    def __init__(self, model, X, Y, weight: float, params: "IL2S"):
        import torch

        self.model = model
        self.X, self.Y, self.weight = X, Y, weight
        self.gen = torch.Generator().manual_seed(int(params.seed))
        n = len(X)
        self.batch = min(int(params.batch_size), n)
        self.per_epoch = -(-n // self.batch)
        steps = max(1, int(params.epochs) * self.per_epoch)
        self.opt = torch.optim.Adam(model.parameters(), lr=float(params.lr))
        self.sched = torch.optim.lr_scheduler.CosineAnnealingLR(self.opt, T_max=steps, eta_min=float(params.lr) / 100)
        self.history = np.empty(int(params.epochs))
        self.done = 0

    def train(self, epochs: int, bar) -> None:
        import torch

        X, Y, n, batch, model = self.X, self.Y, len(self.X), self.batch, self.model
        for _ in range(epochs):
            order = torch.randperm(n, generator=self.gen)
            total = 0.0
            for k in range(self.per_epoch):
                idx = order[k * batch : (k + 1) * batch]
                err = model(X[idx]) - Y[idx]
                loss = self.weight * (err * err).sum(1).mean()
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                self.opt.step()
                self.sched.step()
                model.icnn.project()
                total += loss.detach().item() * len(idx)
            self.history[self.done] = total / n
            bar.update()
            bar.set_postfix(anchor=model.anchor, loss=f"{self.history[self.done]:.4g}", refresh=False)
            self.done += 1

    def recent_loss(self) -> float:
        """Mean training loss over the last tenth of the epochs so far (mini-batch noise averaged out)."""
        k = max(1, self.done // 10)
        return float(self.history[self.done - k : self.done].mean())


def _ints(widths) -> tuple[int, ...]:
    return tuple(int(w) for w in widths)


def _training_points(demos, subsample: int) -> tuple[np.ndarray, np.ndarray]:
    if subsample < 1:
        raise ValueError(f"subsample must be a positive integer, got {subsample}")
    xs, vs = [], []
    for demo in demos:
        keep = np.arange(0, len(demo), subsample)
        if keep[-1] != len(demo) - 1:
            keep = np.append(keep, len(demo) - 1)  # the approach to the goal matters most
        xs.append(demo.x[keep])
        vs.append(demo.xd[keep])
    return np.concatenate(xs), np.concatenate(vs)


def _export(model, scale: float) -> dict[str, np.ndarray]:
    """The learned weights as plain float64 arrays (normalised coordinates) plus the scale."""
    state = {"scale": np.array(scale), "fc_layers": np.array(len(model.nominal.layers))}
    for i, layer in enumerate(model.nominal.layers):
        state[f"fc{i}_w"] = layer.weight.detach().numpy().copy()
        state[f"fc{i}_b"] = layer.bias.detach().numpy().copy()
    state["icnn_widths"] = np.array(model.icnn.widths)
    state["icnn_W"] = model.icnn.W.detach().numpy().copy()
    state["icnn_b"] = model.icnn.b.detach().numpy().copy()
    for i, u in enumerate(model.icnn.U):
        state[f"icnn_U{i}"] = u.detach().numpy().copy()
    return state
