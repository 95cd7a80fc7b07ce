"""Demonstrations: validated on construction, kept in the goal frame (attractor at the origin).

Velocities, when a source does not give them, are the second-order finite difference of
``numpy.gradient(x, t)``: central differences inside, one-sided at both ends.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dsbench.errors import DataError

#: A demo must end within this fraction of the set's workspace size (bounding-box diagonal)
#: of the goal, or within GOAL_ABS_TOL when the workspace is degenerate.
GOAL_REL_TOL = 0.01
GOAL_ABS_TOL = 1e-9


def finite_difference_velocity(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The documented velocity estimate: numpy.gradient along time (2nd order, edges 1st)."""
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is reported by make_demo
        return np.gradient(x, t, axis=0, edge_order=1)


def plain(value) -> str:
    """A number as plain text for messages: 0.1, nan, inf (never a numpy repr)."""
    return repr(float(value))


def at_sample(i: int, lines=None) -> str:
    """'sample i', with the file line it was read from when the source is a text file."""
    return f"sample {i}" if lines is None else f"sample {i} (file line {int(lines[i])})"


@dataclass(frozen=True, eq=False)
class Demo:
    """One demonstration in the goal frame: t (T,), x (T, d), xd (T, d)."""

    t: np.ndarray
    x: np.ndarray
    xd: np.ndarray
    label: str = ""

    @property
    def dim(self) -> int:
        return self.x.shape[1]

    @property
    def dt(self) -> np.ndarray:
        return np.diff(self.t)

    def __len__(self) -> int:
        return len(self.t)


def make_demo(t, x, xd=None, *, label: str = "", where: str = "", lines=None) -> Demo:
    """Build a Demo from raw arrays with validation; ``where`` prefixes every error message.

    ``lines``, when the samples come from a text file, gives each sample's file line for messages.
    """
    loc = f"{where}: " if where else ""
    try:
        t = np.asarray(t, dtype=float)
        x = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{loc}non-numeric values ({exc})") from None
    if t.ndim != 1:
        raise DataError(f"{loc}field t must be a 1-D array, got shape {t.shape}")
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise DataError(f"{loc}field x must be a (T, d) array, got shape {x.shape}")
    if len(t) < 2:
        raise DataError(f"{loc}has {len(t)} sample(s); a demo needs at least 2")
    if len(x) != len(t):
        raise DataError(f"{loc}ragged: t has {len(t)} samples but x has {len(x)}")
    _check_finite(t, "t", loc, lines)
    _check_finite(x, "x", loc, lines)
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        i = int(bad[0]) + 1
        raise DataError(f"{loc}time is not strictly increasing at {at_sample(i, lines)} "
                        f"(t={plain(t[i])} after {plain(t[i - 1])})")
    if xd is None:
        xd = finite_difference_velocity(t, x)
        _check_finite(xd, "xd (finite differences of x)", loc, lines,
                      hint="; positions too large or time steps too small")
    else:
        try:
            xd = np.asarray(xd, dtype=float)
        except (TypeError, ValueError) as exc:
            raise DataError(f"{loc}non-numeric velocities ({exc})") from None
        if xd.ndim == 1:
            xd = xd[:, None]
        if xd.shape != x.shape:
            raise DataError(f"{loc}ragged: velocities have shape {xd.shape} but x has {x.shape}")
        _check_finite(xd, "xd", loc, lines)
    return Demo(t=_read_only(t), x=_read_only(x), xd=_read_only(xd), label=label)


def _read_only(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def _check_finite(arr: np.ndarray, fieldname: str, loc: str, lines=None, hint: str = "") -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = np.argwhere(bad)[0]
        col = f", column {int(idx[1])}" if arr.ndim == 2 else ""
        raise DataError(f"{loc}field {fieldname} has a non-finite value ({plain(arr[tuple(idx)])}) "
                        f"at {at_sample(int(idx[0]), lines)}{col}{hint}")


def _box_diagonal(points: np.ndarray) -> float:
    """Diagonal of the bounding box of ``points`` (n, d) and the origin (the goal); inf on overflow."""
    lo, hi = np.minimum(points.min(axis=0), 0.0), np.maximum(points.max(axis=0), 0.0)
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.linalg.norm(hi - lo))


def _check_ends(labels: list[str], xs: list[np.ndarray], unit: str, *, goal_is_mean: bool) -> None:
    """Every demo must end at the origin (the goal); a failure names the demos at fault.

    When the goal is the mean of the ends, one bad demo drags it away from all the others, so the
    demos blamed are those far from the median of the ends (where the others end).
    """
    size = _box_diagonal(np.concatenate(xs))
    if not np.isfinite(size):
        i = int(np.argmax([np.abs(x).max() for x in xs]))
        raise DataError(f"{labels[i]}: the workspace size (diagonal of the demos' bounding box) is not finite; "
                        f"values as large as {plain(np.abs(xs[i]).max())} {unit} cannot be used")
    tol = max(GOAL_REL_TOL * size, GOAL_ABS_TOL)
    ends = np.array([x[-1] for x in xs])
    miss = np.linalg.norm(ends, axis=1)
    if np.all(miss <= tol):
        return
    reference = "the goal (the mean of the demos' final states)" if goal_is_mean else "the goal"
    if goal_is_mean:
        dev = np.linalg.norm(ends - np.median(ends, axis=0), axis=1)
        if np.any(dev > tol):
            miss, reference = dev, "where the other demos end (the median of the final states)"
    bad = [int(i) for i in np.argsort(-miss, kind="stable") if miss[i] > tol]
    rule = f"(tolerance {tol:.3g} {unit}); demos must end at the goal"
    if len(bad) == 1:
        raise DataError(f"{labels[bad[0]]} ends {miss[bad[0]]:.6g} {unit} from {reference} {rule}")
    listed = ", ".join(f"{labels[i]} ({miss[i]:.3g} {unit})" for i in bad)
    raise DataError(f"{len(bad)} demos end too far from {reference}: {listed} {rule}")


def _label(demos: "DemoSet", i: int) -> str:
    return demos.demos[i].label or f"{demos.source or demos.name}: demo {i}"


@dataclass(frozen=True, eq=False)
class DemoSet:
    """N demonstrations of one motion, in the goal frame, with where they came from.

    ``goal`` is the attractor in the source frame (x_source = x + goal); ``units`` names the
    position unit and time unit, e.g. ("mm", "s"). ``coord_units`` names the unit of each
    coordinate where they differ (a pose: m, m, m, rad, rad, rad); empty means all ``units[0]``.
    Sizes and tolerances are per unit group, never across metres and radians.
    """

    name: str
    demos: tuple[Demo, ...]
    goal: np.ndarray
    units: tuple[str, str] = ("m", "s")
    source: str = ""
    meta: dict = field(default_factory=dict)
    coord_units: tuple[str, ...] = ()

    def __post_init__(self):
        where = self.source or self.name
        if not self.demos:
            raise DataError(f"{where}: no demonstrations")
        dims = {d.dim for d in self.demos}
        if len(dims) > 1:
            first = self.demos[0].dim
            i = next(i for i, d in enumerate(self.demos) if d.dim != first)
            raise DataError(f"{_label(self, i)} has dimension {self.demos[i].dim} but demo 0 has {first} (mixed dimensions)")
        _check_ends([_label(self, i) for i in range(len(self.demos))], [d.x for d in self.demos], self.units[0],
                    goal_is_mean=False)

    @property
    def dim(self) -> int:
        return self.demos[0].dim

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        allx = np.concatenate([d.x for d in self.demos])
        return allx.min(axis=0), allx.max(axis=0)

    @property
    def workspace_size(self) -> float:
        """Diagonal of the demos' bounding box (the goal included)."""
        return _box_diagonal(np.concatenate([d.x for d in self.demos]))

    @property
    def unit_groups(self) -> list[tuple[str, np.ndarray]]:
        """[(unit, coordinate indices)] in order of first appearance; the first is the position
        group (``units[0]``) when the coordinates' units differ."""
        units = self.coord_units or (self.units[0],) * self.dim
        if len(units) != self.dim:
            raise DataError(f"{self.source or self.name}: {len(units)} coordinate units for dimension {self.dim}")
        order = list(dict.fromkeys(units))
        return [(u, np.array([i for i, v in enumerate(units) if v == u])) for u in order]

    def group_workspace_sizes(self) -> list[float]:
        """The workspace size (bounding-box diagonal) of each unit group, in its own unit."""
        allx = np.concatenate([d.x for d in self.demos])
        return [_box_diagonal(allx[:, idx]) for _, idx in self.unit_groups]

    def stacked(self) -> tuple[np.ndarray, np.ndarray]:
        """All states and velocities as (sum T, d) arrays."""
        return (np.concatenate([d.x for d in self.demos]), np.concatenate([d.xd for d in self.demos]))

    def __len__(self) -> int:
        return len(self.demos)

    def __iter__(self):
        return iter(self.demos)


def demo_set(name, demos_raw, *, goal=None, units=("m", "s"), source="", meta=None,
             coord_units=()) -> DemoSet:
    """Build a DemoSet from (t, x[, xd[, label[, lines]]]) tuples given in the source frame.

    ``goal`` defaults to the mean of the demos' last states; every demo is shifted so the goal
    is the origin, and must end there. ``lines``: each sample's line in a text file, for messages.
    """
    where = source or name
    built, lines = [], []
    for i, raw in enumerate(demos_raw):
        t, x, xd, label, at_lines = (tuple(raw) + (None,) * 3)[:5]
        label = label or f"{where}: demo {i}"
        built.append(make_demo(t, x, xd, label=label, where=label, lines=at_lines))
        lines.append(at_lines)
    if not built:
        raise DataError(f"{where}: no demonstrations")
    dims = [d.dim for d in built]
    if len(set(dims)) > 1:
        i = next(i for i, dd in enumerate(dims) if dd != dims[0])
        raise DataError(f"{built[i].label} has dimension {dims[i]} but demo 0 has {dims[0]} (mixed dimensions)")
    goal_is_mean = goal is None
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is reported just below
        goal = np.mean([d.x[-1] for d in built], axis=0) if goal_is_mean else np.asarray(goal, dtype=float).reshape(-1)
        if goal.shape != (dims[0],):
            raise DataError(f"{where}: goal has {goal.size} values but the demos have dimension {dims[0]}")
        if not np.all(np.isfinite(goal)):
            what = "the goal (the mean of the demos' final states)" if goal_is_mean else "the goal"
            raise DataError(f"{where}: {what} is not finite ({', '.join(plain(g) for g in goal)}); "
                            "positions too large or a non-finite goal given")
        xs = [d.x - goal for d in built]
    for d, x, at_lines in zip(built, xs, lines):
        _check_finite(x, "x (in the goal frame)", f"{d.label}: ", at_lines, hint="; positions too large")
    labels = [d.label for d in built]
    _check_ends(labels, xs, units[0], goal_is_mean=goal_is_mean)  # names the bad demo, not the mean's victims
    shifted = tuple(Demo(t=d.t, x=_read_only(x), xd=d.xd, label=d.label) for d, x in zip(built, xs))
    return DemoSet(name=name, demos=shifted, goal=goal, units=tuple(units), source=source, meta=dict(meta or {}),
                   coord_units=tuple(coord_units))
