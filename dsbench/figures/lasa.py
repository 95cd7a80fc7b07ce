"""The LASA figures of the IL2S paper (figs 4-9) and Table 1."""

from __future__ import annotations

import numpy as np
import pandas as pd

from dsbench import lasa
from dsbench.figures.context import FigureContext, Need, needs, per_demo
from dsbench.figures.style import DEMO_COLOUR, REPRO_COLOUR, colour, style
from dsbench.rollout import reproduce

COMPARED = ("il2s", "neum_gpr", "clf_gmr", "seds")
ACTIVATIONS = ("relu", "smooth_relu")  # fig7


def series(ax, label: str) -> None:
    """Record one logical data series on an axes (what the figure tests count)."""
    if not hasattr(ax, "dsbench_series"):
        ax.dsbench_series = []
    ax.dsbench_series.append(label)


def _grid(demos, n: int, margin: float = 0.15, around_goal: float | None = None):
    if around_goal is not None:
        half = around_goal * demos.workspace_size
        lo, hi = np.array([-half, -half]), np.array([half, half])
    else:
        lo, hi = demos.bounds
        lo, hi = np.minimum(lo, 0), np.maximum(hi, 0)
        pad = margin * (hi - lo)
        lo, hi = lo - pad, hi + pad
    xs, ys = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
    X, Y = np.meshgrid(xs, ys)
    return X, Y, np.column_stack([X.ravel(), Y.ravel()])


def draw_field(ax, learner, demos, n: int = 60, around_goal: float | None = None) -> None:
    X, Y, pts = _grid(demos, n, around_goal=around_goal)
    uv = learner.predict(pts)
    speed = np.linalg.norm(uv, axis=1).reshape(X.shape)
    ax.streamplot(X, Y, uv[:, 0].reshape(X.shape), uv[:, 1].reshape(X.shape), density=1.1, color=speed,
                  cmap="Blues", linewidth=0.6, arrowsize=0.6)
    series(ax, "vector field")
    ax.plot([0], [0], marker="*", color="k", markersize=9, linestyle="none")
    ax.set_aspect("equal")


def draw_demos(ax, demos, label="demonstrations") -> None:
    for i, d in enumerate(demos):
        ax.plot(d.x[:, 0], d.x[:, 1], color=DEMO_COLOUR, lw=2.2, alpha=0.8, label=label if i == 0 else None)
    series(ax, label)


def draw_reproductions(ax, learner, demos, colour_=REPRO_COLOUR, label="reproductions", lw=1.2):
    reps = reproduce(learner.predict, demos)
    for i, r in enumerate(reps):
        ax.plot(r[:, 0], r[:, 1], color=colour_, lw=lw, label=label if i == 0 else None)
    series(ax, label)
    return reps


def _units(demos) -> str:
    return demos.units[0]


def _save_ready(fig, title: str):
    fig.suptitle(title)
    return fig


# -- figures ---------------------------------------------------------------------------------------
# each declares with @needs what it reads, so that make_figures runs the missing jobs of all of them in one batch
def _gshape(ctx: FigureContext) -> list[Need]:
    return [Need("il2s", ["lasa/GShape"])]


@needs(_gshape)
def fig4(ctx: FigureContext):
    """IL2S on GShape: training loss per epoch; learned field with demos and reproductions."""
    demos = lasa.load_shape("GShape")
    model = ctx.model("il2s", "lasa/GShape")
    with style() as plt:
        fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.8))
        loss = np.asarray(model.loss_history_, dtype=float)
        a.semilogy(np.arange(1, len(loss) + 1), loss, color=colour("il2s"), label="training loss")
        series(a, "training loss")
        a.set_xlabel("epoch")
        a.set_ylabel("MSE (normalised velocity²)")
        a.set_title("training loss")
        draw_field(b, model, demos)
        draw_demos(b, demos)
        draw_reproductions(b, model, demos)
        b.set_title("learned dynamics")
        b.set_xlabel(f"x ({_units(demos)})")
        b.set_ylabel(f"y ({_units(demos)})")
        b.legend(loc="best")
        return _save_ready(fig, "Fig. 4: IL2S on GShape")


@needs(_gshape)
def fig5(ctx: FigureContext):
    """IL2S on GShape: speed profiles; where the correction acts; Lyapunov level sets."""
    demos = lasa.load_shape("GShape")
    model = ctx.model("il2s", "lasa/GShape")
    with style() as plt:
        fig, (a, b, c) = plt.subplots(1, 3, figsize=(13, 3.8))
        reps = reproduce(model.predict, demos)
        for i, (d, r) in enumerate(zip(demos, reps)):
            a.plot(d.t, np.linalg.norm(d.xd, axis=1), color=DEMO_COLOUR, lw=2, label="demonstrations" if i == 0 else None)
            a.plot(d.t, np.linalg.norm(model.predict(r), axis=1), color=REPRO_COLOUR, lw=1, label="reproductions" if i == 0 else None)
        series(a, "demonstrations")
        series(a, "reproductions")
        a.set_xlabel("time (s)")
        a.set_ylabel(f"speed ({_units(demos)}/s)")
        a.legend()
        a.set_title("velocity profiles")

        X, Y, pts = _grid(demos, 120)
        _, norm = model.correction(pts)
        mesh = b.pcolormesh(X, Y, norm.reshape(X.shape), cmap="magma_r", shading="auto")
        fig.colorbar(mesh, ax=b, label=f"‖correction‖ ({_units(demos)}/s)")
        series(b, "correction norm")
        draw_demos(b, demos)
        b.set_aspect("equal")
        b.set_title("correction term (0 where inactive)")

        V = model.lyapunov(pts).reshape(X.shape)
        levels = np.quantile(V[V > 0], np.linspace(0.02, 0.98, 14))
        cs = c.contour(X, Y, V, levels=np.unique(levels), cmap="viridis", linewidths=0.8)
        series(c, "level sets")
        draw_demos(c, demos)
        c.plot([0], [0], marker="*", color="k", markersize=9)
        c.set_aspect("equal")
        c.set_title("Lyapunov function V")
        del cs
        return _save_ready(fig, "Fig. 5: IL2S on GShape")


@needs(lambda ctx: [Need("il2s", [f"lasa/{shape}" for shape in lasa.SIX])])
def fig6(ctx: FigureContext):
    """IL2S vector fields of the six patterns."""
    with style() as plt:
        fig, axes = plt.subplots(2, 3, figsize=(11, 7))
        for ax, shape in zip(axes.ravel(), lasa.SIX):
            demos = lasa.load_shape(shape)
            model = ctx.model("il2s", f"lasa/{shape}")
            draw_field(ax, model, demos, n=50)
            draw_demos(ax, demos)
            ax.set_title(shape)
        return _save_ready(fig, "Fig. 6: IL2S on the six LASA patterns")


@needs(lambda ctx: [Need("il2s", ["lasa/GShape"], _ablation({"activation": a})) for a in ACTIVATIONS])
def fig7(ctx: FigureContext):
    """GShape with plain ReLU vs the smoothed ReLU; bottom row zooms on the goal."""
    demos = lasa.load_shape("GShape")
    with style() as plt:
        fig, axes = plt.subplots(2, 2, figsize=(9, 8.5))
        for col, activation in enumerate(ACTIVATIONS):
            model = ctx.model("il2s", "lasa/GShape", _ablation({"activation": activation}))
            top, bottom = axes[0, col], axes[1, col]
            draw_field(top, model, demos)
            draw_demos(top, demos)
            draw_reproductions(top, model, demos)
            top.set_title(f"{activation}")
            draw_field(bottom, model, demos, n=80, around_goal=0.05)
            bottom.set_title(f"{activation}: near the goal (±5% of the workspace)")
        return _save_ready(fig, "Fig. 7: plain vs smoothed ReLU in the ICNN (GShape)")


def _fig8_learners(ctx: FigureContext) -> list[str]:
    learners = [l for l in COMPARED if l in _installed()]
    if "il2s" not in learners:
        ctx.require("il2s")
    return learners


@needs(lambda ctx: [Need(learner, ["lasa/six"]) for learner in _fig8_learners(ctx)])
def fig8(ctx: FigureContext):
    """RMSE and DTW (mean ± 1 std over demos) of the compared learners on the six patterns."""
    learners = _fig8_learners(ctx)
    with style() as plt:
        fig, axes = plt.subplots(1, 2, figsize=(12, 3.8))
        width = 0.8 / len(learners)
        x = np.arange(len(lasa.SIX))
        for k, learner in enumerate(learners):
            rows = ctx.rows(learner, ["lasa/six"]).set_index("dataset")
            for ax, metric in zip(axes, ("rmse", "dtw")):
                means = [np.mean(per_demo(rows.loc[[f"lasa/{s}"]], metric)) for s in lasa.SIX]
                stds = [np.std(per_demo(rows.loc[[f"lasa/{s}"]], metric)) for s in lasa.SIX]
                ax.bar(x + (k - (len(learners) - 1) / 2) * width, means, width, yerr=stds, capsize=2,
                       color=colour(learner, k), label=learner)
                series(ax, learner)
        for ax, metric in zip(axes, ("RMSE", "DTW")):
            ax.set_xticks(x, lasa.SIX)
            ax.set_ylabel(f"{metric} (mm)")
            ax.legend()
            ax.set_title(metric)
        return _save_ready(fig, "Fig. 8: accuracy on the six LASA patterns (mean ± 1 std over demos)")


def _il2s_defaults() -> dict:
    from dsbench import registry

    return registry.learners().get("il2s")().get_params()


def _ablation(params: dict) -> dict:
    """IL2S parameters of an ablation (figs 7 and 9): the paper's method with one part changed, so without il2s
    0.18's ``warp_fallback``, which would fit a warped model in place of a variant that reproduces poorly (α = 2.5
    on PShape: 131 mm through the fallback, 198 without) and hide what the ablation shows."""
    return {**params, "warp_fallback": 0} if "warp_fallback" in _il2s_defaults() else params


def _fig9_settings(ctx: FigureContext) -> dict[str, list[tuple[dict, str]]]:
    """{what varies: [(IL2S parameters, label), ...]}: α over two decades around its default, 1-3 ICNN layers."""
    ctx.require("il2s")
    defaults = {**_il2s_defaults(), **ctx.overrides.get("il2s", {})}
    alpha = float(defaults["alpha"])
    widths = list(defaults["icnn_widths"])
    return {
        "α": [(_ablation({"alpha": a}), f"α = {a:g}") for a in (alpha / 10, alpha, alpha * 10)],
        "ICNN depth": [(_ablation({"icnn_widths": [widths[0]] * n}), f"{n} hidden layer{'s' * (n > 1)}")
                       for n in (1, 2, 3)],
    }


@needs(lambda ctx: [Need("il2s", ["lasa/PShape"], params) for options in _fig9_settings(ctx).values()
                    for params, _ in options])
def fig9(ctx: FigureContext):
    """PShape ablations: the decay rate α and the ICNN depth."""
    settings = _fig9_settings(ctx)
    demos = lasa.load_shape("PShape")
    with style() as plt:
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
        for ax, (title, options) in zip(axes, settings.items()):
            draw_demos(ax, demos)
            for k, (params, label) in enumerate(options):
                model = ctx.model("il2s", "lasa/PShape", params)
                dtw = ctx.rows("il2s", ["lasa/PShape"], params)["dtw"].iloc[0]
                draw_reproductions(ax, model, demos, colour_=plt.colormaps["plasma"](0.15 + 0.3 * k),
                                   label=f"{label}: DTW {dtw:.0f} mm")
            ax.plot([0], [0], marker="*", color="k", markersize=9)
            ax.set_aspect("equal")
            ax.legend(fontsize=7)
            ax.set_title(f"PShape, varying {title}")
        return _save_ready(fig, "Fig. 9: IL2S ablations on PShape")


def _installed() -> list[str]:
    from dsbench import registry

    return registry.learners().names()


def _table1_learners() -> list[str]:
    return [l for l in (*COMPARED, "linear") if l in _installed()]


@needs(lambda ctx: [Need(learner, ["lasa/six"]) for learner in _table1_learners()])
def table1(ctx: FigureContext) -> pd.DataFrame:
    """Training time and single-state inference time of each learner on the six patterns."""
    from dsbench.provenance import machine

    learners = _table1_learners()
    out = []
    for learner in learners:
        rows = ctx.rows(learner, ["lasa/six"])
        out.append({"learner": learner, "fit_s_mean": rows["fit_s"].mean(), "fit_s_std": rows["fit_s"].std(ddof=0),
                    "infer_us_median": float(np.median(rows["infer_us"])),
                    "throughput_states_per_s": float(np.median(rows["throughput"])),
                    "machine": "; ".join(sorted(set(rows["machine"])) or [machine()])})
    return pd.DataFrame(out)


FIGURES = {"fig4": fig4, "fig5": fig5, "fig6": fig6, "fig7": fig7, "fig8": fig8, "fig9": fig9, "table1": table1}
