"""What one fitted model looks like: its vector field with streamlines, its Lyapunov level sets
(certified learners), the demonstrations and the protocol's reproductions; and the TCP paths of
UR5e task runs. Used by ``dsbench plot`` and by the report's thumbnails.

The layers are those of the paper figures (:mod:`dsbench.figures.lasa`: ``draw_field``, its
``_grid``, ``draw_demos``, ``draw_reproductions``), so a model looks as it does in ``dsbench
figures``; the report's thumbnails draw the streamlines without their arrow heads (``fast``).
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from dsbench.figures.lasa import _grid, draw_demos, draw_field, draw_reproductions, series
from dsbench.figures.style import DEMO_COLOUR, REPRO_COLOUR, style
from dsbench.rollout import euler, reproduce

LEVEL_COLOUR = "#7b4fa0"
ROLLOUT_COLOUR = "#e07b00"
SUCCESS_COLOUR = "#2e8b57"
FAILURE_COLOUR = "#c0392b"
#: pairs of coordinates drawn for a state of more than two dimensions (the position part of a pose)
PROJECTIONS = ((0, 1), (0, 2), (1, 2))
AXES = "xyz"


@dataclass
class View:
    """What to draw of one model: ``demos`` (a DemoSet or None), ``start`` (one extra rollout)."""

    learner: object
    demos: object = None
    start: np.ndarray | None = None
    grid: int = 50
    title: str = ""
    #: the report's thumbnails: streamlines without matplotlib's arrow heads (a FancyArrowPatch per
    #: streamline, about 1 s of a 1.5 s plot) and a coarse grid of direction arrows instead
    fast: bool = False


def rollout(learner, start, demos=None, factor: float = 5.0) -> np.ndarray:
    """One Euler rollout from ``start``: at the demos' mean step for ``factor`` times their longest
    length (the horizon of the protocol's ``final``), or, without demos, with a step of 1% of the
    start's distance at its initial speed; cut where it first comes within 0.1% of that distance of the goal."""
    x0 = np.asarray(start, dtype=float).reshape(1, -1)
    if demos is not None:
        dt = float(np.mean(np.concatenate([d.dt for d in demos])))
        steps = int(factor * max(len(d) for d in demos))
    else:
        speed = float(np.linalg.norm(learner.predict(x0)))
        dt = 0.01 * float(np.linalg.norm(x0)) / max(speed, 1e-12)
        steps = 2000
    path = euler(learner.predict, x0, np.full(steps, dt))[0]
    dist = np.linalg.norm(path, axis=1)
    near = dist < 1e-3 * max(float(dist[0]), 1e-12)
    if near.any():
        path = path[: int(np.argmax(near)) + 2]
    return path


def _region(demos, extra: list[np.ndarray]):
    """A stand-in for a DemoSet that ``figures.lasa._grid`` reads (``bounds``): the demos' box, the
    goal and the extra points (a start, its rollout), so that the field covers all of them."""
    pts = [np.zeros((1, 2))] + [np.atleast_2d(p)[:, :2] for p in extra if p is not None and np.size(p)]
    if demos is not None:
        lo, hi = demos.bounds
        pts.append(np.vstack([lo[:2], hi[:2]]))
    pts = np.vstack(pts)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = np.maximum(hi - lo, 1e-9 * max(1.0, float(np.abs(pts).max())))
    lo, hi = lo - 0.02 * span, hi + 0.02 * span  # _grid adds its own 15% margin
    return SimpleNamespace(bounds=(lo, hi), workspace_size=float(np.linalg.norm(hi - lo)))


def _within(path, region, factor: float = 3.0):
    """The points of ``path`` inside ``region`` grown ``factor`` times about its centre (a rollout
    that diverges does not shrink the field to nothing)."""
    lo, hi = region.bounds
    centre, half = (lo + hi) / 2, (hi - lo) / 2 * factor
    p = np.asarray(path)[:, :2]
    keep = np.all(np.isfinite(p), axis=1) & np.all(np.abs(p - centre) <= half, axis=1)
    return p[keep]


def draw_flow(ax, learner, region, n: int, fast: bool = False) -> None:
    """The vector field as streamlines coloured by speed: ``figures.lasa.draw_field`` itself, or
    with ``fast`` the same streamlines without arrow heads plus a light grid of direction arrows."""
    if not fast:
        draw_field(ax, learner, region, n=n)
        return
    X, Y, pts = _grid(region, n)
    uv = np.asarray(learner.predict(pts), dtype=float)
    speed = np.linalg.norm(uv, axis=1)
    U, V = uv[:, 0].reshape(X.shape), uv[:, 1].reshape(X.shape)
    arrows = {"num_arrows": 0} if "num_arrows" in inspect.signature(ax.streamplot).parameters else {}
    ax.streamplot(X, Y, U, V, density=0.85, color=speed.reshape(X.shape), cmap="Blues", linewidth=0.6, **arrows)
    k = max(1, n // 11)
    sub = (slice(k // 2, None, k), slice(k // 2, None, k))
    norm = np.where(speed > 0, speed, 1.0).reshape(X.shape)
    step = min(X[0, 1] - X[0, 0], Y[1, 0] - Y[0, 0]) * k
    ax.quiver(X[sub], Y[sub], (U / norm)[sub], (V / norm)[sub], color="#4a6f96", alpha=0.45, angles="xy",
              scale_units="xy", scale=1.0 / (0.45 * step), pivot="mid", width=0.0035, headwidth=4, headlength=4)
    series(ax, "vector field")
    ax.plot([0], [0], marker="*", color="k", markersize=9, linestyle="none")
    ax.set_aspect("equal")


def draw_level_sets(ax, learner, region, n: int, levels: int = 12) -> bool:
    """Contours of V on the field's grid, at quantiles of its values (evenly spread over the
    area); False when V is not usable there (not finite, constant)."""
    X, Y, pts = _grid(region, n)
    V = np.asarray(learner.lyapunov(pts), dtype=float).reshape(X.shape)
    good = V[np.isfinite(V) & (V > 0)]
    if good.size < 4:
        return False
    lv = np.unique(np.quantile(good, np.linspace(0.03, 0.97, levels)))
    if lv.size < 2:
        return False
    ax.contour(X, Y, V, levels=lv, colors=LEVEL_COLOUR, linewidths=0.7, alpha=0.8, linestyles="-")
    ax.plot([], [], color=LEVEL_COLOUR, lw=0.7, label="Lyapunov level sets")
    series(ax, "level sets")
    return True


def _certified(learner) -> bool:
    return bool(getattr(learner, "certified", False)) and callable(getattr(learner, "lyapunov", None))


def draw_model_2d(ax, view: View, *, legend: bool = True) -> dict:
    """Field and streamlines, level sets, demos, reproductions and a rollout of a 2-D model on one
    axes; returns what was drawn ({"level_sets": bool, "reproductions": [...], "rollout": path})."""
    learner, demos = view.learner, view.demos
    drawn = {"level_sets": False, "reproductions": [], "rollout": None}
    path = rollout(learner, view.start, demos) if view.start is not None else None
    # the demos' box, the goal, the start and its rollout: a reproduction that wanders off does not set the view
    region = _region(demos, [view.start, _within(path, _region(demos, [view.start]))] if path is not None else [])
    draw_flow(ax, learner, region, view.grid, view.fast)
    if _certified(learner):
        drawn["level_sets"] = draw_level_sets(ax, learner, region, view.grid)
    if demos is not None:
        draw_demos(ax, demos)
        drawn["reproductions"] = draw_reproductions(ax, learner, demos)
    if path is not None:
        ax.plot(path[:, 0], path[:, 1], color=ROLLOUT_COLOUR, lw=1.6, label="rollout from --start")
        ax.plot([path[0, 0]], [path[0, 1]], marker="o", color=ROLLOUT_COLOUR, markersize=5, linestyle="none")
        series(ax, "rollout")
        drawn["rollout"] = path
    lo, hi = _grid(region, 2)[2].min(axis=0), _grid(region, 2)[2].max(axis=0)
    ax.set_xlim(lo[0], hi[0])  # reproductions that diverge do not stretch the view
    ax.set_ylim(lo[1], hi[1])
    if legend:
        ax.legend(loc="upper right", fontsize=7, framealpha=0.85)
    return drawn


def _legend_below(fig, ax) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=len(handles) if len(handles) <= 3 else 2, fontsize=7.5,
                   frameon=False)


class _Slice:
    """A d-dimensional model seen on the plane of coordinates (i, j) through the goal."""

    def __init__(self, learner, dim: int, i: int, j: int):
        self.learner, self.dim, self.i, self.j = learner, dim, i, j
        self.certified = _certified(learner)

    def _embed(self, pts):
        full = np.zeros((len(pts), self.dim))
        full[:, self.i], full[:, self.j] = pts[:, 0], pts[:, 1]
        return full

    def predict(self, pts):
        return np.asarray(self.learner.predict(self._embed(np.asarray(pts, dtype=float))))[:, [self.i, self.j]]

    def lyapunov(self, pts):
        return self.learner.lyapunov(self._embed(np.asarray(pts, dtype=float)))


def draw_model_nd(axes, view: View) -> dict:
    """A model of 3 or more dimensions: per pair of position coordinates, the field on the plane
    through the goal (other coordinates 0), and the demos, reproductions and rollout projected."""
    learner, demos = view.learner, view.demos
    dim = int(learner.dim_)
    reps = reproduce(learner.predict, demos) if demos is not None else []
    path = rollout(learner, view.start, demos) if view.start is not None else None
    drawn = {"level_sets": False, "reproductions": reps, "rollout": path}
    for ax, (i, j) in zip(axes, PROJECTIONS):
        sl = _Slice(learner, dim, i, j)
        proj = [np.asarray(view.start)[[i, j]]] if view.start is not None else []
        region = _region(SimpleNamespace(bounds=tuple(b[[i, j]] for b in demos.bounds)) if demos is not None else None,
                         proj)
        draw_flow(ax, sl, region, view.grid, view.fast)
        if sl.certified:
            drawn["level_sets"] |= draw_level_sets(ax, sl, region, view.grid)
        if demos is not None:
            for k, d in enumerate(demos):
                ax.plot(d.x[:, i], d.x[:, j], color=DEMO_COLOUR, lw=2.2, alpha=0.8,
                        label="demonstrations" if k == 0 else None)
            for k, r in enumerate(reps):
                ax.plot(r[:, i], r[:, j], color=REPRO_COLOUR, lw=1.2, label="reproductions" if k == 0 else None)
        if path is not None:
            ax.plot(path[:, i], path[:, j], color=ROLLOUT_COLOUR, lw=1.6, label="rollout from --start")
        g = _grid(region, 2)[2]
        ax.set_xlim(g[:, 0].min(), g[:, 0].max())
        ax.set_ylim(g[:, 1].min(), g[:, 1].max())
        ax.set_title(f"{AXES[i]}-{AXES[j]} plane through the goal", fontsize=8)
    return drawn


def model_figure(view: View, *, size: float = 5.0, legend: bool | None = None):
    """The figure of one model (one panel in 2-D, three planes above): (figure, what was drawn).
    The legend goes below the axes (by default, not on the report's thumbnails: the page explains them)."""
    learner = view.learner
    dim = int(learner.dim_)
    units = view.demos.units[0] if view.demos is not None else ""
    with style() as plt:
        if dim == 2:
            fig, ax = plt.subplots(figsize=(size, size * 0.92))
            drawn = draw_model_2d(ax, view, legend=False)
            axes = [ax]
            labels = [("x", "y")]
        else:
            fig, axes = plt.subplots(1, 3, figsize=(size * 2.4, size * 0.92))
            drawn = draw_model_nd(axes, view)
            labels = [(AXES[i], AXES[j]) for i, j in PROJECTIONS]
        for ax, (a, b) in zip(axes, labels):
            ax.set_xlabel(f"{a} ({units})" if units else a)
            ax.set_ylabel(f"{b} ({units})" if units else b)
        if view.title:
            fig.suptitle(view.title, fontsize=10)
        legend = legend if legend is not None else not view.fast
        if legend:
            _legend_below(fig, axes[0])
        if view.fast and dim == 2:  # fixed margins: tight_layout draws the figure once more (a third of the time)
            fig.subplots_adjust(left=0.14, right=0.97, bottom=0.1, top=0.92 if view.title else 0.97)
        else:
            fig.tight_layout(rect=(0, (0.1 if dim == 2 else 0.12) if legend else 0, 1, 1))
        return fig, drawn


# -- UR5e task runs --------------------------------------------------------------------------
@dataclass
class RunPath:
    """One sim run's TCP path in the goal frame (mm), how it ended, and how the row recorded it."""

    start: int
    condition: str
    outcome: str
    recorded: str  # the outcome stored in the results row
    path: np.ndarray


def simulate_paths(task: str, learner, runs: list[dict], seed: int, time_limit: float | None = None,
                   every: int = 10) -> list[RunPath]:
    """Re-run the row's sim runs (same task, start, condition and seed: the sim is deterministic)
    and keep each TCP path (every ``every``-th cycle) in the goal frame, in mm."""
    from dsbench.figures.ur5e import _goal_frame
    from dsbench.pose import PosePolicy
    from dsbench.ur5e import tasks

    conditions = {c.name: c for c in tasks.CONDITIONS[task]}
    out = []
    for rec in runs:
        kw = {} if time_limit is None else {"time_limit": time_limit}
        res = tasks.run(task, PosePolicy(learner), int(rec["start"]), condition=conditions[rec["condition"]],
                        seed=seed, **kw)
        x = _goal_frame(res.trace)
        out.append(RunPath(int(rec["start"]), rec["condition"], res.outcome, rec.get("outcome", ""),
                           np.vstack([x[::every], x[-1:]])))
    return out


def paths_figure(paths: list[RunPath], title: str = "", *, size: float = 3.4):
    """TCP paths in three projections of the goal frame: successes green, failures red (× where
    they ended), the first condition solid and the second dashed; the goal is the star."""
    with style() as plt:
        fig, axes = plt.subplots(1, 3, figsize=(size * 3, size * 1.05))
        conditions = list(dict.fromkeys(p.condition for p in paths))
        for ax, (i, j) in zip(axes, PROJECTIONS):
            for p in paths:
                ok = p.outcome == "success"
                colour = SUCCESS_COLOUR if ok else FAILURE_COLOUR
                ls = "-" if conditions.index(p.condition) == 0 else "--"
                ax.plot(p.path[:, i], p.path[:, j], color=colour, lw=1.0, ls=ls, alpha=0.85)
                ax.plot(p.path[0, i], p.path[0, j], marker="o", color=colour, markersize=3, alpha=0.85)
                if not ok:
                    ax.plot(p.path[-1, i], p.path[-1, j], marker="x", color=colour, markersize=7, mew=1.8)
            ax.plot([0], [0], marker="*", color="k", markersize=10, linestyle="none")
            ax.set_xlabel(f"{AXES[i]} (mm)")
            ax.set_ylabel(f"{AXES[j]} (mm)")
            ax.set_aspect("equal", adjustable="datalim")
            series(ax, "tcp paths")
        handles = [plt.Line2D([], [], color=SUCCESS_COLOUR, lw=1.2, label="success"),
                   plt.Line2D([], [], color=FAILURE_COLOUR, lw=1.2, marker="x", label="failure (× where it ended)")]
        handles += [plt.Line2D([], [], color="0.4", lw=1.0, ls="-" if k == 0 else "--", label=c)
                    for k, c in enumerate(conditions)]
        fig.legend(handles=handles, loc="lower center", fontsize=7.5, ncol=len(handles), frameon=False)
        if title:
            fig.suptitle(title, fontsize=9.5)
        fig.tight_layout(rect=(0, 0.07, 1, 1))
        return fig
