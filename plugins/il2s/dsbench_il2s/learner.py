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

Training these networks is chaotic: a change in the last bit of one product (another
initialisation, another batch size of the batched products) moves a shape's DTW by tens of
percent. So a fit trains several candidates side by side (``candidates``, both anchors each)
and keeps the one, at the checkpoint, whose rollouts from the demo starts stay closest to the
demos by DTW (``_reproduction_error``), instead of trusting one draw. The projection holds for
any decay rate it is evaluated with, so each candidate is also scored at a few faster rates
α' > α (a stronger certificate) and answers with its best (``decay_rates``). Only the copies that
score best at mid-training train to the end (``survivors``, ``halving``: successive halving).
A plain fit whose kept model still reproduces the demos poorly (a convex V cannot follow them: lasa/NShape; poorly:
against their reach, or farther from them than they are from one another), or
still strands probe starts (a V whose valley is so sharp that the protocol's Euler steps chatter across it), is
fitted again with warped and plain copies side by side, and the better of the two fits is kept (``warp_fallback``).
"""

from __future__ import annotations

import functools
import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from dsbench.learner import Learner, is_choice

from dsbench_il2s.inference import ANCHORS, WARP_WEIGHTS, QueryPath

#: training runs in single precision: these small networks train as well, and the batched products
#: of several candidates cost half as much (the query path and model files stay float64)
TRAIN_DTYPE = "float32"

#: the probe starts of ``_returns_home``: how many (at least ``inference.BATCH``, so they take the
#: vectorised path), from a box how much larger than the demos', drawn with which seed; and how
#: many of the protocol's time steps one Euler step of the check spans. 256 since 0.12: a region that strands 2 % of
#: the box escapes 64 probes 27 % of the time (0.98⁶⁴), 256 under 1 %; compiled lasa/Multi_Models_4 seed 1 brought all
#: 64 home and left 1.9 % of 256 (and 3 of the protocol's 100 random starts) short, lasa/Leaf_2 seed 2 0.4 % (6 of 100)
PROBES, PROBE_BOX, PROBE_SEED, PROBE_STRIDE = 256, 1.5, 20261213, 4

#: the guide points of a guided fit (``far_field``): drawn half from the protocol's box (the demos'
#: box enlarged GUIDE_BOX times) and half from the ball round the goal of GUIDE_BALL times the
#: demos' reach (where a robot's starts lie), seeded by (seed, GUIDE_SEED)
GUIDE_BOX, GUIDE_BALL, GUIDE_SEED = 1.5, 1.25, 20261215

#: a fit whose kept model still strands probe starts (after the guided training of ``far_field``)
#: answers with a faster certified decay: α times DECAY_FACTOR, DECAY_FACTOR², ... (at most
#: DECAY_STEPS of them), the first that brings every probe home (``_faster_decay``)
DECAY_FACTOR, DECAY_STEPS = 1.25, 8

#: when no copy's best checkpoint within the slack brings every probe start home, up to this many of the copies'
#: other checkpoints that score within it are probed, best first, before the faster decay (``_train_and_select``):
#: with 16 checkpoints, lasa/BendedLine seed 0 kept a copy at 162 mm through the faster decay where another epoch of
#: a survivor brings every probe home at 30.5 mm
PROBE_RETRIES = 8
FAR_FIELDS = ("auto", "free", "guided")

#: ``compile="auto"`` compiles the training step (torch.compile) for a fit of at least COMPILE_STEPS Adam steps:
#: compiled, a step of the default fit costs about 0.6 of an eager one (lasa/GShape: 5.0 -> 3.1 ms, with a warp
#: 7.4 -> 4.1), but each graph a fit traces (one per number of copies still training: the batch dimension is
#: dynamic) costs about 0.6 s to load from the machine's compile cache and some 15 s to compile the first time
#: on a machine; a short fit (the tests') trains eagerly. A fit records how it trained (``trained_compiled`` in
#: its state).
COMPILE_STEPS, COMPILES = 1000, ("auto", True, False)

#: the second fit of ``warp_fallback``: the settings of the side-by-side entry (leaderboards/lasa-warp.toml), warped
#: and plain copies trained together, two coupling layers of 8 units, with three survivors of the halving (its 16
#: copies are twice the plain fit's): with two, lasa/Sshape seed 0 kept a warped copy at 289 mm where the third
#: reproduces at 78, and the other 15 of the 16 lasa/all jobs that fall back kept the same copy either way
FALLBACK_WARP = {"warp_layers": 2, "warp_width": 8, "warp_plain": True, "survivors": 3}

#: a plain fit also falls back (``warp_fallback``) when its reproductions stray from the demos by more than this times
#: the demos' own disagreement, their mean pairwise DTW (``_demo_spread``): a model farther from the demos than they
#: are from one another has not learned their motion. The relative threshold measures against the demos' reach, which
#: on a shape whose demos agree closely lets a poor fit pass: lasa/Sine seed 2 reproduced 69.2 mm from its demos
#: (0.044 of the reach, under 0.06) where they lie 57.3 mm from one another. 1 is the rule's own scale, tuned on no
#: shape; demos drawn from far-apart starts (lasa/Multi_Models_*: 550-630 mm apart) leave it to the relative threshold
SPREAD_FALLBACK = 1.0

#: the decay rates a candidate is also scored with (``decay_rates`` of them): α·RATE_FACTOR, α·RATE_FACTOR², ...
RATE_FACTOR = math.sqrt(2.0)


class IL2S(Learner):
    """Stable DS policy: FCNN dynamics projected onto the decrease condition of an ICNN Lyapunov function.

    Hyperparameters (all keyword-only):

    alpha         decay rate α of the certificate V̇ ≤ −αV − βε‖x‖², in 1 / (the data's time unit)
    beta          the extra rate β near the goal, where V ≈ ε‖x‖² decays at α + β (1 / time unit):
                  with α alone, a start that reaches the goal's neighbourhood on a sluggish f̂ closes
                  in at α / 2 in distance, too slowly for the protocol's horizon (lasa/Sharpc)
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
                  "auto": a candidate with each (each fails on some LASA shapes; ``anchor_`` says
                  which was kept)
    candidates    independently initialised models trained side by side (each with both anchors
                  under "auto": 2 x candidates models); fit keeps the one whose reproductions of
                  the demos stray least (their DTW, ``_reproduction_error``; ``selection_`` lists them).
                  Batched: the copies train as one model with a leading copy dimension (the default: 4 x 2 = 8)
    checkpoints   how often every candidate is scored: at this many epochs evenly spaced over the
                  second half of training, each ranked at the better of α and 2α (α alone if
                  ``decay_rates`` < 2); the best candidate at its best checkpoint is kept,
                  unless its flow strands a start near the demos (``_returns_home``): then the
                  next best that does not. A thread scores each checkpoint while the copies train on
                  (the same fit, bit for bit, with a core to spare in less time)
    survivors     how many copies train on after the halving: those scoring best there (the others stop,
                  and stay candidates with the checkpoints they reached; 0: every copy trains to the end)
    halving       when the copies are cut to the survivors, as a fraction of the epochs (0.5: at epoch 250
                  of 500, before the first checkpoint), ranked by their reproductions' DTW at the better
                  of α and 2α (α alone if ``decay_rates`` < 2)
    epochs        passes over the (subsampled) demo points
    lr            Adam learning rate at the start; decays by cosine to lr / 100
    batch_size    demo points per Adam step
    subsample     keep every k-th demo sample for training (LASA is sampled far denser than it varies)
    seed          seeds initialisation and mini-batch order: training is deterministic
    far_field     how f̂ is trained away from the demos: "free" (on the demo points alone: h extrapolates
                  as it likes, and on the UR5e sets every candidate sent probe starts 0.5 m away),
                  "guided" (also on guide points: states of the protocol's start box and of the ball
                  of 1.25 times the demos' reach that lie farther than ``guide_gap`` from every demo
                  sample, with the velocity −k x of the best isotropic linear DS k fitted to the
                  demos), or "auto": free, then guided if no free candidate brings the probe starts
                  home (``_returns_home``); ``far_field_`` says which the kept model used
    guide_gap     how far a guide point keeps from the demos, times the demos' reach (normalised)
    guide_points  guide points drawn per training point, from each of the two regions (before the
                  ones near the demos are dropped)
    decay_rates   how many faster decay rates each copy's best checkpoint is also scored with, α·√2ᵏ for
                  k = 1 … decay_rates (0: α alone): the copy answers with the rate whose reproductions
                  stray least, and the copies are ranked at their best rates
    slack         how much worse than the best-scoring copy (a fraction of its score) a copy may score
                  and still be kept for bringing more probe starts home
    warp_layers   coupling layers of a learned diffeomorphism φ on which V is built, V(x) = σ(g₀(φ(x))) +
                  ε‖φ(x) − φ(0)‖² (``networks.StableDynamics``): V's sublevel sets need not be convex, so
                  demos whose distance to the goal rises and falls (lasa/Sine, NShape) need not be bent by
                  the projection; the certificate is unchanged. 0 (the default): V on x itself
    warp_width    tanh units of each coupling layer's network
    warp_bound    bound on each coupling layer's log-scale (φ stays a proper diffeomorphism)
    warp_plain    with a warp, also train every candidate without it (V on x itself, from the same initial
                  networks) and keep whichever copy reproduces the demos best, as ``anchor="auto"`` does for
                  the anchors: 2 x the copies; a kept unwarped copy answers through the plain query path.
                  ``warped_`` says which was kept
    warp_fallback when a fit without a warp keeps a model whose reproductions stray from the demos by more than
                  this fraction of their reach (``_relative_error``: the mean DTW over √(samples per demo), an
                  RMS distance, over the demos' largest distance to the goal) or by more than the demos stray from
                  one another (their mean pairwise DTW, ``SPREAD_FALLBACK``), or one that still strands probe
                  starts after every other remedy (faster decay, the copies past the slack), it fits again with
                  FALLBACK_WARP (warped and plain copies side by side) and keeps that fit's model if it brings
                  more probe starts home, or as many and reproduces the demos better; ``fallback_`` says what
                  happened. 0: never
    compile       compile the training step with torch.compile (True), train eagerly (False), or "auto":
                  compiled for a fit of at least COMPILE_STEPS steps when a C++ compiler is found. The
                  two round differently, and training is chaotic, so a compiled fit is another fit of the
                  same distribution, not the eager one's bits

    The projection can be evaluated with any rate α' ≥ α: V̇ ≤ −α'V − βε‖x‖² is then enforced, a
    stronger certificate. Each copy's best checkpoint is scored at α·√2ᵏ (k ≤ ``decay_rates``) and
    answers with its best-scoring rate. A kept model that still strands probe starts (its flow obeys
    the certificate but decays too slowly for the protocol's horizon) is then queried with a larger
    rate still, the smallest of its rate·1.25ᵏ (k ≤ 8) that brings every probe home; ``alpha_`` is
    the rate the model answers with, and the certificate holds with it.

    Coordinates are normalised per unit group (``DemoSet.unit_groups``: metres and radians each by
    their own largest magnitude) for training, and scaled back in ``predict``.
    """

    name = "il2s"
    certified = True
    param_docs = {  # one line each; the class docstring says more
        "alpha": "decay rate α of the certificate V̇ ≤ −αV − βε‖x‖², in 1 / (the data's time unit)",
        "beta": "extra decay rate β near the goal (V ≈ ε‖x‖² decays at α + β), in 1 / (time unit)",
        "eps": "weight ε of V's quadratic term, in normalised coordinates",
        "d": "width of the smooth ReLU's quadratic segment (normalised units of g)",
        "damping": "κ of the far-field pull −κρ(‖x‖)x home where there is no data, in 1 / (time unit)",
        "damping_radius": "where the pull starts, times the demos' largest distance to the goal (0: everywhere)",
        "fcnn_widths": "hidden widths of the nominal FCNN (tanh)",
        "icnn_widths": "hidden widths of the ICNN g of the Lyapunov function",
        "activation": '"smooth_relu" (C¹, the method) or "relu" (the paper\'s ablation)',
        "anchor": '"tangent", "value" (the paper\'s) or "auto" (a candidate with each): how g is anchored at the goal',
        "candidates": "models trained side by side; fit keeps the one reproducing the demos best",
        "checkpoints": "times each candidate is scored over the second half of training (at the better of α and 2α)",
        "survivors": "copies trained on after the halving, those scoring best there (0: all)",
        "halving": "when copies are cut to the survivors, as a fraction of the epochs",
        "epochs": "passes over the (subsampled) demo points",
        "lr": "Adam learning rate at the start (cosine decay to lr / 100)",
        "batch_size": "demo points per Adam step",
        "subsample": "train on every k-th demo sample",
        "seed": "seeds initialisation and mini-batch order (training is deterministic)",
        "far_field": '"free", "guided" (guide points away from the demos head home) or "auto" (guided if free strands a probe)',
        "guide_gap": "how far guide points keep from the demo samples, times the demos' reach",
        "guide_points": "guide points drawn per training point from each region (box and ball)",
        "slack": "a copy is kept for bringing every probe home only if it scores within (1 + slack) of the best",
        "decay_rates": "faster decay rates α·√2ᵏ (k = 1 … decay_rates) each candidate is also scored with (0: α alone)",
        "warp_layers": "coupling layers of the learned coordinates φ that V is built on (0: V on x itself)",
        "warp_width": "tanh units of each coupling layer of φ",
        "warp_bound": "bound on each coupling layer's log-scale",
        "warp_plain": "with a warp, also train each candidate without it and keep the better (true/false)",
        "warp_fallback": "fit again with warped and plain copies when the reproductions stray by more than this "
                         "fraction of the demos' reach, or more than the demos from one another (0: never)",
        "compile": "compile the training step: true, false, or auto (fits of at least "
                   f"{COMPILE_STEPS} steps, if a C++ compiler is found)",
    }
    param_choices = {"compile": COMPILES}  # a run file's "auto", true or false (the default alone is a string)

    def __init__(
        self,
        *,
        alpha: float = 0.25,
        beta: float = 0.5,
        eps: float = 0.01,
        d: float = 0.1,
        damping: float = 0.1,
        damping_radius: float = 0.0,
        fcnn_widths: tuple[int, ...] = (64, 64),
        icnn_widths: tuple[int, ...] = (32, 32),
        activation: str = "smooth_relu",
        anchor: str = "auto",
        candidates: int = 4,
        checkpoints: int = 16,
        survivors: int = 2,
        halving: float = 0.5,
        epochs: int = 500,
        lr: float = 3e-3,
        batch_size: int = 256,
        subsample: int = 4,
        seed: int = 0,
        far_field: str = "auto",
        guide_gap: float = 0.15,
        guide_points: float = 1.0,
        slack: float = 0.25,
        decay_rates: int = 6,
        warp_layers: int = 0,
        warp_width: int = 16,
        warp_bound: float = 1.0,
        warp_plain: bool = False,
        warp_fallback: float = 0.06,
        compile: str | bool = "auto",
    ):
        self.alpha = alpha
        self.beta = beta
        self.eps = eps
        self.d = d
        self.damping = damping
        self.damping_radius = damping_radius
        self.fcnn_widths = fcnn_widths
        self.icnn_widths = icnn_widths
        self.activation = activation
        self.anchor = anchor
        self.candidates = candidates
        self.checkpoints = checkpoints
        self.survivors = survivors
        self.halving = halving
        self.epochs = epochs
        self.lr = lr
        self.batch_size = batch_size
        self.subsample = subsample
        self.seed = seed
        self.far_field = far_field
        self.guide_gap = guide_gap
        self.guide_points = guide_points
        self.slack = slack
        self.decay_rates = decay_rates
        self.warp_layers = warp_layers
        self.warp_width = warp_width
        self.warp_bound = warp_bound
        self.warp_plain = warp_plain
        self.warp_fallback = warp_fallback
        self.compile = compile

    # -- training ---------------------------------------------------------------------------
    @classmethod
    def warm_up(cls) -> None:
        """Pay this process's one-off costs of a first fit, so that timing one measures the fit (``dsbench bench``):
        importing torch (about 1.6 s here) and torch.optim's first optimiser, which imports torch._dynamo (1.7 s).
        Left out of the module's imports so that loading a model to query it needs no torch."""
        import torch

        torch.optim.Adam([torch.zeros(1, requires_grad=True)], fused=True)
        if _compiler_found():  # and torch.compile's first use in a process, which imports inductor (about 1 s)
            torch.compile(_warm_graph, dynamic=False, fullgraph=True)(torch.ones(2))
        # and the query path's compiled kernels, loaded from numba's cache (0.6-0.8 s), which a fit's selection
        # calls first: a model of one unit per network has their types (the layers are packed in one vector)
        tiny = {"fc_layers": np.array(1), "fc0_w": np.eye(2), "fc0_b": np.zeros(2), "icnn_widths": np.array([1]),
                "icnn_W": np.ones((2, 2)), "icnn_b": np.zeros(2), "icnn_U0": np.ones((1, 1)), "scale": np.ones(2)}
        path = QueryPath(tiny, alpha=0.25, eps=0.01, d=0.1, kind="smooth_relu")
        path.predict(np.ones((1, 2)))
        path.euler(np.ones((1, 2)), np.zeros((1, 1)))  # the selection's rollouts (0.17)

    def _check_params(self) -> None:
        """Refuse bad values before training (the driver calls this before any job starts)."""
        if self.anchor not in (*ANCHORS, "auto"):
            raise ValueError(f"anchor must be one of {(*ANCHORS, 'auto')}, got {self.anchor!r}")
        if self.far_field not in FAR_FIELDS:
            raise ValueError(f"far_field must be one of {FAR_FIELDS}, got {self.far_field!r}")
        if not float(self.guide_gap) >= 0 or not float(self.guide_points) > 0:
            raise ValueError(f"guide_gap must be >= 0 and guide_points > 0, got {self.guide_gap}, {self.guide_points}")
        if not float(self.slack) >= 0:
            raise ValueError(f"slack must be >= 0, got {self.slack}")
        if not float(self.beta) >= 0:
            raise ValueError(f"beta must be >= 0, got {self.beta}")
        if not float(self.warp_fallback) >= 0:
            raise ValueError(f"warp_fallback must be >= 0 (0: never), got {self.warp_fallback}")
        for name in ("candidates", "checkpoints", "subsample"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)}")
        if int(self.survivors) < 0:
            raise ValueError(f"survivors must be >= 0 (0: every copy trains to the end), got {self.survivors}")
        if not 0.0 < float(self.halving) <= 1.0:
            raise ValueError(f"halving must be a fraction of the epochs in (0, 1], got {self.halving}")
        if int(self.decay_rates) < 0:
            raise ValueError(f"decay_rates must be >= 0 (0: the parameter alpha alone), got {self.decay_rates}")
        if int(self.warp_layers) < 0:
            raise ValueError(f"warp_layers must be >= 0 (0: no warp), got {self.warp_layers}")
        if not is_choice(self.compile, COMPILES):  # True and False by identity: _compiles reads 1 as neither
            raise ValueError(f"compile must be one of {COMPILES}, got {self.compile!r}")
        if not is_choice(self.warp_plain, (True, False)):
            raise ValueError(f"warp_plain must be true or false, got {self.warp_plain!r}")
        if self.compile is True and not _compiler_found():
            raise ValueError("compile=True needs a C++ compiler (torch.compile's CPU backend), and none was found")
        if int(self.warp_layers) and (int(self.warp_width) < 1 or not float(self.warp_bound) > 0):
            raise ValueError(f"warp_width must be a positive integer and warp_bound > 0, got {self.warp_width}, "
                             f"{self.warp_bound}")

    def fit(self, demos) -> "IL2S":
        self._check_params()
        x, xd = _training_points(demos, int(self.subsample))
        # one length per unit group (metres, radians): a uniform scaling within each keeps the geometry
        # of V and of the projection, and no unit swamps another (on one-unit data: the largest |x|)
        scale = _group_scales(x, demos)
        states, _ = demos.stacked()
        reach = float(np.sqrt(((states / scale) ** 2).sum(1)).max())  # the demos' reach, normalised
        start = float(self.damping_radius) * reach
        modes = {"free": (False,), "guided": (True,), "auto": (False, True)}[self.far_field]
        picked, reserve = None, []  # reserve: the copies no probe check reached, of every fit (free, guided)
        for guided in modes:
            X, Y = x / scale, xd / scale
            if guided:
                gx, gv = _guide_points(demos, X, scale, reach, float(self.guide_gap), float(self.guide_points),
                                       int(self.seed))
                X, Y = np.concatenate([X, gx]), np.concatenate([Y, gv])
            state, history, unchecked = self._train_and_select(X, Y, len(x), scale, start, demos)
            reserve += [(score, {**s, "far_field_guided": np.array(guided)}, h) for score, s, h in unchecked]
            # the guided fit replaces the free one only if it brings more probe starts home
            if picked is None or _home_of(state) > _home_of(picked[0]):
                picked = state, history, guided
            if _home_of(picked[0]) == 1:  # a snapshot brings every probe start home
                break
        state, self.loss_history_, guided = picked
        state = {**state, "far_field_guided": np.array(guided)}
        if _home_of(state) < 1.0:
            state = self._faster_decay(state, demos)
            if _final_home(state) < 1.0:
                state, self.loss_history_ = self._past_the_slack(state, self.loss_history_, reserve, demos)
        state, self.loss_history_ = self._warp_fallback(state, self.loss_history_, demos)
        self._set_state(state)
        self.dim_ = x.shape[1]
        return self

    def _warp_fallback(self, state, history, demos):
        """``state`` and ``history``, or those of a second fit with FALLBACK_WARP when this fit has no warp and its
        kept model's relative reproduction error exceeds ``warp_fallback``, its reproductions stray from the demos
        farther than SPREAD_FALLBACK times the demos from one another, or it strands probe starts: the second fit's
        model if it brings more probe starts home, or as many and reproduces the demos better.

        A convex V bends the flow wherever the demos' distance to the goal rises and falls, so on a few shapes no
        plain copy follows them; the warp (see ``warp_layers``) does, but costs a fit of twice the copies, and on
        the UR5e sets its copies that reproduce best collide more often, so it runs only where the plain fit falls
        short. The error threshold is set from the tuning shapes: their plain fits' median relative error is 0.031
        (seeds 0-2), the default is about twice that. A plain fit that strands probes at every faster rate and past
        the slack is a certified flow whose rollouts do not all come home, which convergence comes before: on the
        2-core AVX-512 VM lasa/BendedLine seed 0 kept a copy whose V has a valley so narrow that the protocol's Euler
        steps chatter across it (98.7 % of the probes and 95 of 100 random starts home at every rate up to 6α; with
        a tenth of the step, 2α brings them home); its warped fit brings every start home at 30.9 mm against 26.4.
        The state records both fits' scores (``fallback_scores``), the demos' spread they were held to
        (``fallback_spread``), the probe starts each brings home (``fallback_homes``) and which was kept
        (``fallback_kept``)."""
        limit = float(self.warp_fallback)
        if int(self.warp_layers) or not limit > 0:
            return state, history
        plain, home = _reproduction_error(self._query_path(state), demos), _final_home(state)
        spread = _demo_spread(demos)
        # an infinite score (a diverging rollout) falls back too
        if not (_relative_error(plain, demos) > limit or plain > SPREAD_FALLBACK * spread or home < 1.0):
            return state, history
        second = type(self)(**{**self.get_params(), **FALLBACK_WARP}).fit(demos)
        warped, second_home = _reproduction_error(second._path, demos), _final_home(second._state)
        better = second_home > home or (second_home == home and warped < plain)
        kept, kept_history = (second._state, second.loss_history_) if better else (state, history)
        return {**kept, "fallback_scores": np.array([plain, warped]), "fallback_spread": np.array(spread),
                "fallback_homes": np.array([home, second_home]), "fallback_kept": np.array(better)}, kept_history

    def _faster_decay(self, state: dict[str, np.ndarray], demos) -> dict[str, np.ndarray]:
        """``state`` answering with the smallest α·DECAY_FACTORᵏ that brings every probe start home (α: the
        rate the selection gave it), or the one that brings most home (ties: the smaller). The trained networks are unchanged: only the
        projection is stricter, V̇ ≤ −α'V − βε‖x‖² with α' > α, so the certificate still holds. lasa/Sshape
        seed 0 (0.7.0): 84 % of probes and 83 of 100 protocol starts home at α = 0.25, all at 0.39
        (DTW 76.3 mm against 69.5); trained with α = 0.6 instead, all home at 144 mm."""
        alpha = self._rate(state)
        # checked at the protocol's own time step, not the selection's PROBE_STRIDE times longer one: where V has
        # a sharp valley the long steps chatter across it and stall, and no faster rate looks better (lasa/BendedLine
        # seed 2 under a training variant: at the long step every rate up to 1.25⁴α left 2-3 % of the probes short,
        # and 4 of 100 protocol starts stalled 14 mm from the goal; at the protocol's step 1.25³α brought all home)
        best_home, best_alpha = _returns_home(self._query_path(state), demos, stride=1), alpha
        if alpha > 0 and best_home < 1.0:
            for k in range(1, DECAY_STEPS + 1):
                trial = alpha * DECAY_FACTOR ** k
                home = _returns_home(self._query_path({**state, "alpha": np.array(trial)}), demos, stride=1)
                if home > best_home:
                    best_home, best_alpha = home, trial
                if home == 1.0:
                    break
        return {**state, "alpha": np.array(best_alpha), "alpha_home": np.array(best_home)}

    def _past_the_slack(self, state, history, reserve, demos):
        """The best-scoring copy that brings every probe start home among those no check reached (scoring
        beyond the slack, of the free and the guided fit), when the kept ``state`` strands probes at every
        faster rate; else ``state``. Convergence comes before the slack: a certified flow that leaves starts
        short of the goal is a defect, a reproduction up to a few times worse is a cost. Under leave one demo
        out, lasa/BendedLine folds 2, 4, 6 (0.13) kept a value-anchored copy whose Euler steps stall at the
        edge of its flat region (6-13 % of the random starts short at every rate the fit tries, up to
        1.25⁸α ≈ 6α, and at 8α); the next copies bring every start home, at 32.8, 38.0, 98.2 mm on the unseen
        demo against 27.0, 21.4, 71.6."""
        for _, candidate, kept_history in sorted(reserve, key=lambda entry: entry[0]):
            home = _returns_home(self._query_path(candidate), demos)
            if home == 1.0:
                m, k = (int(v) for v in candidate["selection_kept"])
                checked = candidate["selection_home"].copy()
                checked[m, k] = home
                return {**candidate, "selection_home": checked, "selection_past_slack": np.array(True)}, kept_history
        return state, history

    def _train_and_select(self, X, Y, n_demo: int, scale, start, demos):
        """Train the candidates on normalised points (X, Y), the demos' first n_demo rows (guide points after
        them); the kept snapshot's state, its loss history, and the copies no probe check reached (score, state
        as if kept, history: ``_past_the_slack``'s reserve)."""
        import torch
        from tqdm.auto import tqdm

        from dsbench_il2s.networks import StableDynamics

        inits = int(self.candidates)
        epochs = int(self.epochs)
        marks = _checkpoints(epochs, int(self.checkpoints))
        anchors = ANCHORS if self.anchor == "auto" else (self.anchor,)
        # copy k: (initialisation, anchor, warped); every anchor, and with warp_plain both with and without the
        # warp, from the same initial networks
        warps = (True, False) if int(self.warp_layers) and self.warp_plain else (bool(int(self.warp_layers)),)
        plan = [(i, a, w) for i in range(inits) for w in warps for a in anchors]
        threads = torch.get_num_threads()
        # these networks are tiny: one thread is as fast, and the result cannot depend on the core count
        torch.set_num_threads(1)
        # some shapes drive gradients into subnormal floats, which the CPU handles ~100x slower:
        # flushing them to zero made Angle's fit 2.8x faster (and stays deterministic)
        torch.set_flush_denormal(True)
        # the checkpoints are scored in a thread of their own while the copies train on (0.17): a score is a
        # function of its snapshot alone, the rollouts and DTW run compiled without the GIL, and one thread runs
        # them in the order they were asked for, so a fit is the same bit for bit, on one core or more. The
        # thread flushes subnormals too, as the scoring did in this thread before
        pool = ThreadPoolExecutor(1, thread_name_prefix="il2s-score", initializer=torch.set_flush_denormal,
                                  initargs=(True,))
        try:
            X = torch.from_numpy(X).to(getattr(torch, TRAIN_DTYPE))
            Y = torch.from_numpy(Y).to(getattr(torch, TRAIN_DTYPE))
            # a loss of order one whatever the data's speed, so one learning rate fits all sets; from the
            # demo points alone (guide points add to the loss, they do not rescale it)
            weight = 1.0 / float((Y[:n_demo] * Y[:n_demo]).sum(1).mean().clamp_min(1e-24))
            common = dict(alpha=float(self.alpha), beta=float(self.beta), eps=float(self.eps), d=float(self.d),
                          kind=self.activation, damping=float(self.damping), damping_start=start,
                          warp_layers=int(self.warp_layers), warp_width=int(self.warp_width),
                          warp_bound=float(self.warp_bound))
            model = StableDynamics(X.shape[1], _ints(self.fcnn_widths), _ints(self.icnn_widths),
                                   anchors=tuple(a for _, a, _ in plan), warped=tuple(w for _, _, w in plan),
                                   **common).to(getattr(torch, TRAIN_DTYPE))
            _initialise(model, [i for i, _, _ in plan], int(self.seed))
            run = _Training(model, X, Y, weight, self)
            bar = tqdm(total=epochs, desc=f"il2s fit ({len(plan)} candidates)", leave=False, disable=None)
            # per checkpoint: every copy's score at α, its rank (the better of α and 2α), each as the thread's
            # future, and its exported state (None: stopped)
            scores, ranks, snapshots = [], [], []
            survivors, cut = int(self.survivors), max(1, round(epochs * float(self.halving)))
            halves = 0 < survivors < len(plan) and cut < marks[-1]  # survivors=0: every copy trains to the end
            halving = None  # the epoch of the halving and every copy's score there, once it happened
            for event in sorted({*marks, cut} if halves else marks):
                run.train(event - run.done, bar)
                # every training copy as it is now, scored by how well its rollouts reproduce the demos
                exported = [None] * len(plan)
                for position, k in enumerate(run.live):
                    exported[k] = {**_export(model, position, scale, warped=plan[k][2]),
                                   "damping_start": np.array(start),
                                   "trained_compiled": np.array(run.compiled),
                                   "beta": np.array(float(self.beta)), "anchor_tangent": np.array(plan[k][1] == "tangent")}
                now = [None if e is None else pool.submit(self._score, e, demos) for e in exported]
                # and at 2α, as the selection ranks copies at their best rate (``_at_two_rates``)
                both = self._at_two_rates(now, exported, demos, pool)
                if event in marks:
                    scores.append(now)
                    ranks.append(both)
                    snapshots.append(exported)
                if halves and event == cut:
                    # successive halving: a copy behind at mid-training seldom ends best, and a step costs about
                    # the copies it carries. Each copy is ranked at the better of α and 2α, as the selection ranks
                    # copies at their best rate: of 0.9.0's lasa/NShape, Multi_Models_3, Sine, Sshape, Worm and
                    # Zshape seed 0 fits, the kept copy ranked among the two best at epoch 250 at α in 4, at the
                    # better of α and 2α in all 6 (NShape's strays at α and traces the N at 2α). The survivors train
                    # on as beside all of them, up to rounding (a copy's products round by where it sits in the
                    # batch); the others stop, candidates with the checkpoints they reached
                    both = _results(both)
                    ranked = np.where(np.isfinite(both), both, np.inf)
                    run.keep(sorted(sorted(range(len(plan)), key=lambda k: (ranked[k], k))[:survivors]))
                    halving = (event, both)
            bar.close()
            scores, ranks = [_results(row) for row in scores], [_results(row) for row in ranks]
        finally:
            pool.shutdown(cancel_futures=True)
            torch.set_num_threads(threads)
            torch.set_flush_denormal(False)  # torch's default; it has no getter to restore a caller's choice
        scores, ranks = np.array(scores), np.array(ranks)
        # each copy's best checkpoint, best copy first, as long as it scores within (1 + slack) of the best:
        # the first that also brings every probe start home is kept; if none does, the one that brings
        # most home (a check costs a 5x-long rollout, so each copy is checked once: several checkpoints
        # of one copy tend to strand the same starts). Without the slack a copy 7x worse than the best
        # was kept for bringing home the 3% of probes the best one stranded (lasa/Sshape seed 1: 527 mm
        # DTW instead of 68 mm); a fit that strands some is trained again guided (``far_field``).
        # each copy's best checkpoint: the best of its ranks (0.16: 16 checkpoints ranked at two rates instead of 4 at
        # α; the plugin README's "0.16" gives the figures), where a copy that strays at α but traces the demos at 2α
        # comes in with its best epoch
        best = np.argmin(np.where(np.isfinite(ranks), ranks, np.inf), axis=0)
        # each copy's best checkpoint scored again at faster certified decay rates: it answers with the
        # rate that reproduces the demos best (lasa/NShape seed 0: the tangent copy 681 mm at α, 105 at 2α)
        rates = float(self.alpha) * RATE_FACTOR ** np.arange(int(self.decay_rates) + 1)
        by_rate = np.empty((len(plan), len(rates)))  # copy, rate: the score of its best checkpoint
        for k in range(len(plan)):
            m = best[k]
            if snapshots[m][k] is None:  # stopped at the halving, before the first checkpoint: no candidate
                by_rate[k] = np.nan
                continue
            by_rate[k] = [scores[m, k]] + [_reproduction_error(self._query_path({**snapshots[m][k], "alpha": np.array(r)}),
                                                               demos) for r in rates[1:]]
        ranked = np.where(np.isfinite(by_rate), by_rate, np.inf)
        score, choice = ranked.min(axis=1), ranked.argmin(axis=1)  # each copy at its best rate
        for k in np.flatnonzero(choice):  # the copies that answer faster than α
            snapshots[best[k]][k] = {**snapshots[best[k]][k], "alpha": np.array(rates[choice[k]])}
        order = sorted(range(len(plan)), key=lambda k: (score[k], k))
        home = np.full(scores.shape, -1.0)  # the fraction of probe starts brought home; -1: not checked
        mark, kept = best[order[0]], order[0]
        bound = (1.0 + float(self.slack)) * score[kept]
        # the copies within the slack, best first (the best copy is one of them, unless no copy scores finite)
        within = [k for k in order if np.isfinite(score[k]) and score[k] <= bound]
        # each one's best checkpoint, then, if none brings every probe home, up to ``PROBE_RETRIES`` of their other
        # checkpoints that score within the slack at α, best first, before the faster decay of ``fit``
        retries = sorted((scores[m, k], m, k) for k in within for m in range(len(scores))
                         if m != best[k] and scores[m, k] <= bound)
        for m, k in [(best[k], k) for k in within] + [(m, k) for _, m, k in retries[:PROBE_RETRIES]]:
            home[m, k] = _returns_home(self._query_path(snapshots[m][k]), demos)
            if home[m, k] > home[mark, kept]:
                mark, kept = m, k
            if home[m, k] == 1.0:
                break
        selection = {"selection_scores": scores, "selection_epochs": np.array(marks), "selection_home": home,
                     "selection_tangent": np.array([a == "tangent" for _, a, _ in plan]),
                     "selection_warped": np.array([w for _, _, w in plan]),
                     "selection_kept": np.array([mark, kept]), "selection_rates": rates,
                     # per checkpoint and copy: the rank that picked each copy's best checkpoint (better of α, 2α)
                     "selection_ranks": ranks,
                     "selection_rate_scores": by_rate,
                     # where the copies were cut to the survivors, and their scores there (NaN: no halving)
                     "selection_halving": np.array(np.nan if halving is None else halving[0], float),
                     "selection_halving_scores": np.array(np.full(len(plan), np.nan) if halving is None else halving[1])}
        # the copies no check reached, each at its best checkpoint and rate with the selection as if kept there,
        # for ``_past_the_slack``
        unchecked = [(score[k], {**snapshots[best[k]][k], **selection, "selection_kept": np.array([best[k], k])},
                      run.history[k, : marks[best[k]]].copy())
                     for k in order if np.isfinite(score[k]) and home[best[k], k] < 0]
        # the loss history up to the kept checkpoint (later epochs only appended to it)
        return {**snapshots[mark][kept], **selection}, run.history[kept, : marks[mark]].copy(), unchecked

    def _at_two_rates(self, now: list, exported: list, demos, pool) -> list:
        """Each copy's score ``now`` (at α, the thread's future) and, if ``decay_rates`` >= 2, the better of it and its
        score at 2α: how the halving and the checkpoints rank copies (the selection then answers each at its best
        rate), as futures of ``pool``. lasa/NShape's tangent copies stray at α and trace the N at 2α (0.9.0 seed 0:
        681 mm at α, 105 at 2α)."""
        if int(self.decay_rates) < 2:
            return list(now)
        twice = [None if e is None else pool.submit(self._score, {**e, "alpha": np.array(2.0 * float(self.alpha))},
                                                    demos) for e in exported]
        return [v if w is None else _Better(v, w) for v, w in zip(now, twice)]

    def _score(self, state: dict[str, np.ndarray], demos) -> float:
        """How far the reproductions of a snapshot (at the rate it holds, else ``alpha``) stray from the demos."""
        return _reproduction_error(self._query_path(state), demos)

    # -- queries ----------------------------------------------------------------------------
    def predict(self, x):
        # the control loop's (1, dim) float64 array skips the general input check (a microsecond)
        if type(x) is not np.ndarray or x.shape != self._one_shape or x.dtype != np.float64:
            x = self.check_input(x)
        return self._path.predict(x)

    def lyapunov(self, x):
        """V(x), dimensionless; V(0) = 0, V > 0 elsewhere, V̇ ≤ −αV along predict."""
        x = self.check_input(x)
        return self._path.lyapunov(x)

    def lyapunov_gradient(self, x):
        """∇V(x) in 1 / (the data's length unit)."""
        x = self.check_input(x)
        return self._path.parts(x)["grad_V"]

    def nominal(self, x):
        """The nominal dynamics f̂(x) before the projection, in the data's units."""
        x = self.check_input(x)
        return self._path.parts(x)["nominal"]

    def correction(self, x):
        """(term, norm): what the projection subtracts from f̂ at x, and its length; 0 where V already decreases fast enough."""
        x = self.check_input(x)
        parts = self._path.parts(x)
        term = parts["correction"]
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
        self.anchor_ = _anchor(state)
        #: whether the kept model was trained with guide points away from the demos (``far_field``)
        self.far_field_ = "guided" if bool(state.get("far_field_guided", False)) else "free"
        #: whether the kept model builds V on a warp φ (``warp_layers``; with ``warp_plain`` the fit picks)
        self.warped_ = "warp_layers" in state and int(state["warp_layers"]) > 0
        #: ``warp_fallback``: "not needed" (no second fit), "kept the first fit" or "kept the second fit"
        self.fallback_ = ("not needed" if "fallback_kept" not in state
                          else "kept the second fit" if bool(state["fallback_kept"]) else "kept the first fit")
        self._one_shape = (1, np.asarray(state["icnn_W"]).shape[1])
        #: the decay rate the model answers with: ``alpha``, the selection's faster rate, or ``_faster_decay``'s
        self.alpha_ = self._rate(state)
        self._path = self._query_path(state)

    def _rate(self, state: dict[str, np.ndarray]) -> float:
        """The decay rate a state answers with: its own (0.7.1: a faster decay; 0.8: the selection's), else the parameter."""
        return float(state["alpha"]) if "alpha" in state else float(self.alpha)

    def _query_path(self, state: dict[str, np.ndarray]) -> QueryPath:
        return QueryPath(state, alpha=self._rate(state), eps=self.eps, d=self.d, kind=self.activation,
                         damping=self.damping, anchor=_anchor(state))

    @property
    def selection_(self) -> dict[str, np.ndarray]:
        """The candidates of the fit, per checkpoint epoch and candidate: reproduction error at α (data units;
        since 0.9 NaN at the checkpoints after a copy stopped training, ``survivors``),
        whether they brought the probe starts home (1, 0; -1: not checked), the anchors, and which was kept;
        since 0.8 also the decay rates tried and, per candidate, its best checkpoint's error at each; since 0.10
        the halving's epoch and every copy's error there (``halving``; NaN where no halving happened); since 0.13
        which copies were warped; since 0.14 whether the kept copy scored beyond the slack (``_past_the_slack``)."""
        s = self._state
        if "selection_scores" not in s:  # files before 0.4 trained one model
            return {}
        mark, kept = (int(v) for v in s["selection_kept"])
        out = {"reproduction_error": s["selection_scores"], "epochs": s["selection_epochs"], "home": s["selection_home"],
               "anchor": np.where(s["selection_tangent"], "tangent", "value"), "kept": (mark, kept)}
        if "selection_rates" in s:
            out.update(rates=s["selection_rates"], rate_error=s["selection_rate_scores"])
        if "selection_ranks" in s:  # since 0.16: each checkpoint's rank, the better of its scores at α and 2α
            out.update(rank=s["selection_ranks"])
        if "selection_halving" in s:
            out.update(halving_epoch=float(s["selection_halving"]), halving_error=s["selection_halving_scores"])
        if "selection_warped" in s:  # since 0.13: which copies built V on the warp (``warp_plain``)
            out.update(warped=s["selection_warped"])
        # since 0.14: whether the kept copy scored beyond the slack, kept for bringing every probe home
        out.update(past_slack=bool(s.get("selection_past_slack", False)))
        return out


class _Better:
    """The better of two scores that are futures of the scoring thread, once both are in (``_results``)."""

    def __init__(self, a, b):
        self.a, self.b = a, b

    def result(self) -> float:
        return min(self.a.result(), self.b.result())


def _results(futures: list) -> list[float]:
    """The scores of a checkpoint's futures, in the copies' order (NaN: a copy no longer training)."""
    return [np.nan if f is None else f.result() for f in futures]


class _Training:
    """All copies of a batched model under one Adam with a cosine learning-rate decay; their losses are summed."""

    def __init__(self, model, X, Y, weight: float, params: "IL2S"):
        import torch

        self.model = model
        # a tensor, not a float: a compiled graph would take a float as a constant, and each data set's weight
        # would then compile a graph of its own instead of reusing the machine's cached one
        self.X, self.Y, self.weight = X, Y, torch.tensor(weight, dtype=X.dtype)
        self.gen = torch.Generator().manual_seed(int(params.seed))
        n = len(X)
        self.batch = min(int(params.batch_size), n)
        self.per_epoch = -(-n // self.batch)
        steps = max(1, int(params.epochs) * self.per_epoch)
        # fused: one kernel for every parameter instead of a dozen small operations each (a fifth of a step)
        self.opt = torch.optim.Adam(model.parameters(), lr=float(params.lr), fused=True)
        self.sched = torch.optim.lr_scheduler.CosineAnnealingLR(self.opt, T_max=steps, eta_min=float(params.lr) / 100)
        self.history = np.full((len(model.anchors), int(params.epochs)), np.nan)  # per copy, mean loss per epoch
        self.compiled = _compiles(params.compile, steps)
        self.loss = _losses
        if self.compiled:
            # a fresh start for dynamo's in-process caches (the compiled code comes from the disk cache): the graphs
            # of an earlier fit would count towards its recompile limit, past which it silently runs eagerly, and a
            # fit's result would depend on the fits its process ran before
            torch._dynamo.reset()
            # static weight shapes (one graph per number of copies), the batch dimension dynamic (marked in
            # ``train``), no graph breaks: all of the step or an error
            self.loss = torch.compile(_losses, dynamic=False, fullgraph=True)
        self.live = list(range(len(model.anchors)))  # the copies still training, in the model's order
        self.done = 0

    def keep(self, copies: list[int]) -> None:
        """Train only ``copies`` (of the original numbering, ascending) from now on: the model and Adam's
        moments are cut to them, so every later step costs only theirs."""
        positions = [self.live.index(k) for k in copies]
        params = list(self.model.parameters())
        moments = [{name: value for name, value in self.opt.state[p].items()} for p in params]
        self.model.keep(positions)
        self.opt.zero_grad(set_to_none=True)  # gradients of the old shape would not fit the cut parameters
        index = np.asarray(positions)
        for p, state in zip(params, moments):  # Adam's step count is shared; its moments are per copy
            for name in ("exp_avg", "exp_avg_sq"):
                if name in state:
                    self.opt.state[p][name] = state[name][index].clone()
        self.live = list(copies)

    def train(self, epochs: int, bar) -> None:
        import torch

        X, Y, n, batch, model = self.X, self.Y, len(self.X), self.batch, self.model
        for _ in range(epochs):
            order = torch.randperm(n, generator=self.gen)
            total = torch.zeros(len(model.anchors), dtype=torch.float64)
            for k in range(self.per_epoch):
                idx = order[k * batch : (k + 1) * batch]
                xb, yb = X[idx], Y[idx]
                if self.compiled:  # one graph for every batch size (a guided fit's last batch varies by shape)
                    torch._dynamo.mark_dynamic(xb, 0)
                    torch._dynamo.mark_dynamic(yb, 0)
                losses = self.loss(model, xb, yb, self.weight)
                self.opt.zero_grad(set_to_none=True)
                losses.sum().backward()  # copies share no weights: each gets its own gradient
                self.opt.step()
                self.sched.step()
                model.icnn.project()
                total += losses.detach().double() * len(idx)
            self.history[self.live, self.done] = (total / n).numpy()
            bar.update()
            bar.set_postfix(loss=f"{np.nanmin(self.history[:, self.done]):.4g}", refresh=False)
            self.done += 1


def _losses(model, X, Y, weight):
    """Each copy's weighted mean squared velocity error on the batch (X, Y): what a training step minimises.
    ``weight`` is a 0-d tensor (``_Training``), so that a compiled graph does not bake it in as a constant."""
    err = model(X) - Y
    return weight * (err * err).sum(-1).mean(-1)


def _warm_graph(x):
    return x * 2.0


def _compiles(setting, steps: int) -> bool:
    """Whether a training of ``steps`` Adam steps under ``IL2S(compile=setting)`` runs compiled."""
    return setting is True or (setting == "auto" and steps >= COMPILE_STEPS and _compiler_found())


@functools.cache
def _compiler_found() -> bool:
    """Whether torch.compile's CPU backend finds the C++ compiler it builds its kernels with."""
    import shutil

    from torch._inductor import cpp_builder

    try:
        return shutil.which(cpp_builder.get_cpp_compiler()) is not None
    except Exception:  # inductor raises when no compiler it knows is installed
        return False


def _initialise(model, inits: list[int], seed: int) -> None:
    """Give copy k the initial weights of initialisation inits[k], drawn from (seed, inits[k]) alone.

    Copies with the same initialisation start equal, and initialisation i does not depend on how
    many candidates train beside it (``candidates=1`` trains exactly the first of any larger fit).
    """
    import itertools

    import torch

    from dsbench_il2s.networks import ICNN, Nominal, Warp

    dim = model.icnn.W.shape[2]
    fcnn_widths = tuple(w.shape[1] for w in model.nominal.weights[:-1])
    parts = [model.nominal, model.icnn] if model.warp is None else [model.nominal, model.icnn, model.warp]
    with torch.no_grad():
        for i in sorted(set(inits)):
            torch.manual_seed(int(np.random.SeedSequence([seed, i]).generate_state(1)[0]))
            fresh = [Nominal(dim, fcnn_widths), ICNN(dim, model.icnn.widths)]
            if model.warp is not None:  # drawn after the others: a plain fit's draws are unchanged
                fresh.append(Warp(dim, 1, len(model.warp.masks), model.warp.W1[0].shape[1], model.warp.bound))
            one = itertools.chain(*(m.parameters() for m in fresh))
            ours = itertools.chain(*(m.parameters() for m in parts))
            for mine, theirs in zip(ours, one, strict=True):
                for k in (k for k, j in enumerate(inits) if j == i):
                    mine[k] = theirs[0]


def _home_of(state: dict[str, np.ndarray]) -> float:
    """The fraction of probe starts the kept snapshot of a selection brings home."""
    m, k = state["selection_kept"]
    return float(state["selection_home"][m, k])


def _final_home(state: dict[str, np.ndarray]) -> float:
    """The fraction of probe starts a fitted model brings home at the rate it answers with (``_faster_decay``'s
    check where that ran, else the selection's)."""
    return float(state.get("alpha_home", _home_of(state)))


def _relative_error(score: float, demos) -> float:
    """A reproduction error (``_reproduction_error``: a mean DTW, the root of a sum of squared distances over at
    least one pair per sample) as a fraction of the demos' reach: over √(samples per demo), an RMS distance, over
    the first unit group's largest distance to the goal. The LASA shapes' plain fits: 0.006 (Line) to 0.09."""
    states, _ = demos.stacked()
    reach = float(np.linalg.norm(states[:, demos.unit_groups[0][1]], axis=1).max())
    return score / max(reach * math.sqrt(float(np.mean([len(d) for d in demos]))), 1e-300)


def _checkpoints(epochs: int, count: int) -> list[int]:
    """``count`` epochs evenly spaced over the second half of training, the last one at the end."""
    if count < 1:
        raise ValueError(f"checkpoints must be a positive integer, got {count}")
    marks = sorted({max(1, round(epochs * (1 - 0.5 * j / count))) for j in range(count)})
    return marks if epochs > 0 else [0]


def _returns_home(path, demos, stride: int = PROBE_STRIDE) -> float:
    """The fraction of probe starts round the demos that the flow brings home, in the sense of protocol v1.

    PROBES starts drawn (fixed seed) from the demos' bounding box enlarged PROBE_BOX times about
    its centre, as many from the ball of the demos' reach, and (since 0.9) the demos' own first
    states, rolled out for EXTEND_FACTOR times the longest demo's duration, must all come
    within CONVERGED_FRACTION of the workspace of the goal in every unit group (protocol v2: metres
    and radians each against their own group's workspace, never one size across both). A fit never
    keeps a candidate that reproduces the demos well but strands a start nearby when another one does not.
    """
    from dsbench.evaluation import CONVERGED_FRACTION, EXTEND_FACTOR

    lo, hi = demos.bounds
    centre, half = (lo + hi) / 2, (hi - lo) / 2 * PROBE_BOX
    x = centre + np.random.default_rng(PROBE_SEED).uniform(-1, 1, (PROBES, len(lo))) * half
    # and as many from the ball of the demos' reach round the goal, per unit group: a robot starts at
    # the demos' distance from any side, not only inside their box (the UR5e grasp starts lie outside it)
    states, _ = demos.stacked()
    rng = np.random.default_rng(PROBE_SEED + 1)
    ball = np.empty((PROBES, len(lo)))
    for _, idx in demos.unit_groups:
        u = rng.standard_normal((PROBES, len(idx)))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        reach = np.linalg.norm(states[:, idx], axis=1).max()
        ball[:, idx] = u * reach * rng.uniform(0, 1, (PROBES, 1)) ** (1 / len(idx))
    # and the demos' starts, each at its own pace, as the protocol checks them first: 0.9.0's lasa/NShape seed 2
    # brought every box and ball probe home but left the first demo's start 0.734 mm out (tolerance 0.706)
    steps_of = np.array([(d.t[-1] - d.t[0]) / (len(d) - 1) for d in demos])
    x = np.concatenate([x, ball, np.stack([d.x[0] for d in demos])])
    # the protocol's horizon in ``stride`` times fewer, longer Euler steps, stopping once all are home
    dt = stride * np.concatenate([np.full(2 * PROBES, steps_of.mean()), steps_of])[:, None]
    groups = [idx for _, idx in demos.unit_groups]
    tolerances = CONVERGED_FRACTION * np.asarray(demos.group_workspace_sizes())
    steps = -(-EXTEND_FACTOR * max(len(d) for d in demos) // stride)

    def home(x) -> np.ndarray:  # per start: every unit group within its tolerance (NaN: not home)
        return np.all([np.linalg.norm(x[:, idx], axis=1) <= tol for idx, tol in zip(groups, tolerances)], axis=0)

    with np.errstate(all="ignore"):
        for step in range(1, steps + 1):
            x = x + dt * path.predict(x)
            # stop early once every start is home or lost (non-finite: it never comes back)
            if step % 50 == 0 and np.all(home(x) | ~np.isfinite(x).all(axis=1)):
                break
    return float(home(x).mean())


def _reproduction_error(path, demos) -> float:
    """How far a model's reproductions of the demos stray from them: their mean DTW, as protocol v2 scores them.

    Each demo's start is rolled out as in the protocol (``dsbench.rollout.reproduce``: the demo's
    own length and time step) and compared with the demo by ``dsbench.metrics.dtw``, in the data's
    units. Until 0.6 the score was the symmetric mean closest-point distance, which is timing-free:
    a flow that traces the path but stalls before its end scored well, and on lasa/WShape the kept
    snapshot (closest-point 3.6 mm) stalled 17 mm short of the goal after the demos' duration
    (DTW 295 mm). With several unit groups (a pose: m and rad) each group is first scaled by the
    ratio of the first group's workspace size to its own, so an error counts as much in either and
    the score is in the first unit.
    """
    from dsbench.metrics import dtw

    weights = _unit_weights(demos)
    errors = []
    for r, demo in zip(_reproductions(path, demos), demos):
        if not np.all(np.isfinite(r)):
            return float("inf")
        errors.append(dtw(r * weights, demo.x * weights))
    return float(np.mean(errors))


def _unit_weights(demos) -> np.ndarray:
    """Per coordinate, the ratio of the first unit group's workspace size to its own group's (1 on one-unit data):
    scaled by these, an error counts as much in metres as in radians, and is measured in the first unit."""
    sizes = demos.group_workspace_sizes()
    weights = np.ones(demos.dim)
    for (_, idx), size in zip(demos.unit_groups, sizes):
        weights[idx] = sizes[0] / max(size, 1e-12)
    return weights


def _demo_spread(demos) -> float:
    """How far the demos stray from one another: their mean pairwise DTW, weighted as ``_reproduction_error``
    weighs a reproduction against its demo (so the two compare), over every unordered pair (DTW is symmetric);
    infinite for a single demo, which has no spread to compare with."""
    from dsbench.metrics import dtw

    weights = _unit_weights(demos)
    paths = [demo.x * weights for demo in demos]
    pairs = [dtw(a, b) for i, a in enumerate(paths) for b in paths[i + 1:]]
    return float(np.mean(pairs)) if pairs else float("inf")


def _reproductions(path, demos) -> list[np.ndarray]:
    """``dsbench.rollout.reproduce(path.predict, demos)`` bit for bit (tested), through the query path's compiled
    Euler loop (``QueryPath.euler``), which releases the GIL: each demo from its first state at its own time step,
    as many states; a shorter demo's padding steps have dt = 0. Any other ``path`` (a test's) needs only predict."""
    from dsbench import rollout

    lengths = [len(d) for d in demos]
    dt = np.zeros((len(demos), max(lengths) - 1))
    for row, demo in zip(dt, demos):
        row[: len(demo) - 1] = demo.dt
    x0 = np.stack([d.x[0] for d in demos])
    states = path.euler(x0, dt) if isinstance(path, QueryPath) else rollout.euler(path.predict, x0, dt)
    return [states[i, :n] for i, n in enumerate(lengths)]


def _group_scales(x: np.ndarray, demos) -> np.ndarray:
    """One normalising length per coordinate: the largest |x| of its unit group (metres, radians)."""
    scale = np.empty(x.shape[1])
    for _, idx in demos.unit_groups:
        scale[idx] = max(float(np.abs(x[:, idx]).max()), 1e-12)
    return scale


def _guide_points(demos, X: np.ndarray, scale: np.ndarray, reach: float, gap: float, per_point: float,
                  seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Guide points of a guided fit, normalised: (states, velocities) where the demos say nothing.

    ``per_point`` x len(X) states each from the protocol's start box (the demos' box enlarged
    GUIDE_BOX times about its centre) and from the ball of GUIDE_BALL x ``reach`` round the goal
    (the starts of a robot task lie there, not only in the box); those within ``gap`` x ``reach``
    of a demo sample are dropped, so near the demos only the demos teach f̂. Their velocity is that
    of the stable linear DS ẋ = A x fitted to the demos (dsbench's ``linear`` baseline: least squares
    with A + Aᵀ ≺ 0, so it heads home from everywhere, at the demos' pace, and its curvature turns a
    far start onto the demos' approach direction).
    """
    from scipy.spatial import cKDTree

    states, _ = demos.stacked()
    xs = states / scale
    A = _linear_per_group(demos)
    A = A * scale[None, :] / scale[:, None]  # in normalised coordinates: S⁻¹ A S
    rng = np.random.default_rng(np.random.SeedSequence([seed, GUIDE_SEED]))
    n, dim = max(1, int(round(per_point * len(X)))), X.shape[1]
    lo, hi = demos.bounds
    centre, half = (lo + hi) / 2 / scale, (hi - lo) / 2 * GUIDE_BOX / scale
    box = centre + rng.uniform(-1, 1, (n, dim)) * half
    u = rng.standard_normal((n, dim))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    ball = u * (GUIDE_BALL * reach * rng.uniform(0, 1, (n, 1)) ** (1 / dim))  # uniform in the ball
    points = np.concatenate([box, ball])
    distance, _ = cKDTree(xs).query(points)
    points = points[distance > gap * reach]
    return points, points @ A.T


def _linear_per_group(demos) -> np.ndarray:
    """The stable linear DS of the demos (dsbench's ``linear`` baseline), fitted on each unit group
    alone and assembled block-diagonally: the far field then moves positions and orientation each
    home on its own; a 6-D fit couples them, and on the UR5e grasp-pose starts 1 and 3 its
    rotation-driven sideways motion swept the gripper into the satellite (as the ``linear`` row does)."""
    from dsbench.baseline import LinearDS
    from dsbench.data import demo_set

    A = np.zeros((demos.dim, demos.dim))
    for unit, idx in demos.unit_groups:
        part = demo_set(f"{demos.name}[{unit}]", [(d.t, d.x[:, idx], d.xd[:, idx]) for d in demos],
                        goal=np.zeros(len(idx)), units=(unit, demos.units[1]))
        A[np.ix_(idx, idx)] = LinearDS().fit(part).A_
    return A


def _anchor(state: dict[str, np.ndarray]) -> str:
    """The anchor a model state was trained with; files before 0.3 have no flag and used "value"."""
    return "tangent" if bool(state.get("anchor_tangent", False)) else "value"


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


def _export(model, k: int, scale: float, warped: bool = True) -> dict[str, np.ndarray]:
    """Copy k's learned weights as plain float64 arrays (normalised coordinates) plus the scale; its warp's
    only if it is a warped copy (an unwarped one's φ is the identity: its state is a plain model's)."""

    def out(t) -> np.ndarray:
        return t[k].detach().double().numpy().copy()

    state = {"scale": np.array(scale, dtype=float), "fc_layers": np.array(len(model.nominal.weights))}
    for i, (w, b) in enumerate(zip(model.nominal.weights, model.nominal.biases)):
        state[f"fc{i}_w"] = out(w)
        state[f"fc{i}_b"] = out(b)[0]
    state["icnn_widths"] = np.array(model.icnn.widths)
    state["icnn_W"] = out(model.icnn.W)
    state["icnn_b"] = out(model.icnn.b)[0]
    for i, u in enumerate(model.icnn.U):
        state[f"icnn_U{i}"] = out(u)
    if model.warp is not None and warped:
        state["warp_layers"], state["warp_bound"] = np.array(len(model.warp.masks)), np.array(model.warp.bound)
        for i, layer in enumerate(zip(model.warp.W1, model.warp.b1, model.warp.W2, model.warp.b2)):
            for name, p in zip(WARP_WEIGHTS, layer):
                state[f"warp{i}_{name}"] = out(p)
    return state
