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
    return np.gradient(x, t, axis=0, edge_order=1)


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


def make_demo(t, x, xd=None, *, label: str = "", where: str = "") -> Demo:
    """Build a Demo from raw arrays with validation; ``where`` prefixes every error message."""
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
    _check_finite(t, "t", loc)
    _check_finite(x, "x", loc)
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        i = int(bad[0]) + 1
        raise DataError(f"{loc}time is not strictly increasing at sample {i} (t={t[i]!r} after {t[i - 1]!r})")
    if xd is None:
        xd = finite_difference_velocity(t, x)
    else:
        try:
            xd = np.asarray(xd, dtype=float)
        except (TypeError, ValueError) as exc:
            raise DataError(f"{loc}non-numeric velocities ({exc})") from None
        if xd.ndim == 1:
            xd = xd[:, None]
        if xd.shape != x.shape:
            raise DataError(f"{loc}ragged: velocities have shape {xd.shape} but x has {x.shape}")
        _check_finite(xd, "xd", loc)
    return Demo(t=_read_only(t), x=_read_only(x), xd=_read_only(xd), label=label)


def _read_only(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def _check_finite(arr: np.ndarray, fieldname: str, loc: str) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = np.argwhere(bad)[0]
        row = int(idx[0])
        col = f", column {int(idx[1])}" if arr.ndim == 2 else ""
        raise DataError(f"{loc}field {fieldname} has a non-finite value ({arr[tuple(idx)]!r}) at sample {row}{col}")


def _label(demos: "DemoSet", i: int) -> str:
    return demos.demos[i].label or f"{demos.source or demos.name}: demo {i}"


@dataclass(frozen=True, eq=False)
class DemoSet:
    """N demonstrations of one motion, in the goal frame, with where they came from.

    ``goal`` is the attractor in the source frame (x_source = x + goal); ``units`` names the
    position unit and time unit, e.g. ("mm", "s").
    """

    name: str
    demos: tuple[Demo, ...]
    goal: np.ndarray
    units: tuple[str, str] = ("m", "s")
    source: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        where = self.source or self.name
        if not self.demos:
            raise DataError(f"{where}: no demonstrations")
        dims = {d.dim for d in self.demos}
        if len(dims) > 1:
            first = self.demos[0].dim
            i = next(i for i, d in enumerate(self.demos) if d.dim != first)
            raise DataError(f"{_label(self, i)} has dimension {self.demos[i].dim} but demo 0 has {first} (mixed dimensions)")
        size = self.workspace_size
        tol = max(GOAL_REL_TOL * size, GOAL_ABS_TOL)
        for i, d in enumerate(self.demos):
            miss = float(np.linalg.norm(d.x[-1]))
            if miss > tol:
                raise DataError(
                    f"{_label(self, i)} ends {miss:.6g} {self.units[0]} from its goal "
                    f"(tolerance {tol:.3g}); demos must end at the goal"
                )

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
        lo, hi = self.bounds
        lo, hi = np.minimum(lo, 0.0), np.maximum(hi, 0.0)
        return float(np.linalg.norm(hi - lo))

    def stacked(self) -> tuple[np.ndarray, np.ndarray]:
        """All states and velocities as (sum T, d) arrays."""
        return (np.concatenate([d.x for d in self.demos]), np.concatenate([d.xd for d in self.demos]))

    def __len__(self) -> int:
        return len(self.demos)

    def __iter__(self):
        return iter(self.demos)


def demo_set(name, demos_raw, *, goal=None, units=("m", "s"), source="", meta=None) -> DemoSet:
    """Build a DemoSet from (t, x[, xd]) tuples given in the source frame.

    ``goal`` defaults to the mean of the demos' last states; every demo is shifted so the goal
    is the origin, and must end there.
    """
    where = source or name
    built = []
    for i, raw in enumerate(demos_raw):
        t, x, xd, label = (tuple(raw) + (None, None))[:4]
        label = label or f"{where}: demo {i}"
        built.append(make_demo(t, x, xd, label=label, where=label))
    if not built:
        raise DataError(f"{where}: no demonstrations")
    dims = [d.dim for d in built]
    if len(set(dims)) > 1:
        i = next(i for i, dd in enumerate(dims) if dd != dims[0])
        raise DataError(f"{built[i].label} has dimension {dims[i]} but demo 0 has {dims[0]} (mixed dimensions)")
    goal = np.mean([d.x[-1] for d in built], axis=0) if goal is None else np.asarray(goal, dtype=float).reshape(-1)
    if goal.shape != (dims[0],):
        raise DataError(f"{where}: goal has {goal.size} values but the demos have dimension {dims[0]}")
    shifted = tuple(Demo(t=d.t, x=_read_only(d.x - goal), xd=d.xd, label=d.label) for d in built)  # validated above
    return DemoSet(name=name, demos=shifted, goal=goal, units=tuple(units), source=source, meta=dict(meta or {}))
