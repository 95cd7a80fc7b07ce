"""The learner contract (scikit-learn style) and the safe model file format.

A learner subclasses :class:`Learner`:

* ``__init__`` takes keyword hyperparameters only and stores them under the same names;
* ``fit(demos) -> self``; learned state lives in attributes ending in ``_``;
* ``predict(x)`` maps an (n, d) batch of goal-frame states to velocities, numpy in and out
  (starting with ``x = self.check_input(x)``);
* ``state_dict()`` / ``load_state_dict(state)`` expose the learned state as numpy arrays, which
  ``save``/``load`` write as an ``.npz`` with a JSON header, read with ``allow_pickle=False``:
  loading a model file never executes code from it;
* a learner with a Lyapunov certificate sets ``certified = True`` and implements
  ``lyapunov(x) -> (n,)``; :func:`dsbench.stability.check_certificate` checks it.
"""

from __future__ import annotations

import inspect
import json
import numbers
import zipfile
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from dsbench.errors import DsbenchError, ModelFileError, NotFittedError
from dsbench.files import atomic_write
from dsbench.provenance import versions_for

FORMAT = "dsbench-model-v1"
_FLOAT64 = np.dtype(np.float64)
_META_KEY = "__dsbench_meta__"


class Learner:
    """Base class: parameter handling, input checks and the model file format."""

    #: registry name, set by the registering plugin's class (used in model files)
    name: ClassVar[str] = ""
    #: True when the learner exposes ``lyapunov(x)`` with V(0)=0, V>0 and V decreasing along f
    certified: ClassVar[bool] = False
    #: one line per hyperparameter, shown by ``dsbench learners --params``
    param_docs: ClassVar[dict[str, str]] = {}
    #: the values of a hyperparameter that takes one of a fixed set, checked instead of its default's type: the
    #: set may mix types (IL2S's ``compile``: "auto", True or False, which a run file or ``-p`` writes as
    #: "auto", true or false)
    param_choices: ClassVar[dict[str, tuple]] = {}

    # -- parameters -------------------------------------------------------------------------
    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return [
            p.name
            for p in sig.parameters.values()
            if p.name != "self" and p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
        ]

    @classmethod
    def param_defaults(cls) -> dict[str, Any]:
        """Each hyperparameter's default (``inspect.Parameter.empty`` where there is none)."""
        sig = inspect.signature(cls.__init__)
        return {name: sig.parameters[name].default for name in cls._param_names()}

    @classmethod
    def validate_params(cls, params: dict) -> "Learner":
        """A learner built from ``params``, each checked against its default's type, then by
        ``_check_params``: a bad value stops a run before any job starts, as one line."""
        defaults = cls.param_defaults()
        label = cls.name or cls.__name__
        for key, value in params.items():
            if key in cls.param_choices:
                if not is_choice(value, cls.param_choices[key]):
                    raise DsbenchError(f"learner {label!r}: parameter {key} must be one of "
                                       f"{_choices_text(cls.param_choices[key])}, got {value!r}")
            elif key in defaults and (want := _type_mismatch(value, defaults[key])):
                raise DsbenchError(f"learner {label!r}: parameter {key} must be {want} like its default "
                                   f"{defaults[key]!r}, got {value!r}")
        try:
            learner = cls(**params)
            learner._check_params()
        except (TypeError, ValueError) as exc:
            raise DsbenchError(f"learner {label!r}: {exc}") from None
        return learner

    def _check_params(self) -> None:
        """Override to refuse bad hyperparameter values (raise ValueError); the driver calls it before any job."""

    def get_params(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params) -> "Learner":
        valid = set(self._param_names())
        for key, value in params.items():
            if key not in valid:
                raise ValueError(f"{type(self).__name__} has no parameter {key!r} (valid: {sorted(valid)})")
            setattr(self, key, value)
        return self

    def clone(self) -> "Learner":
        return type(self)(**self.get_params())

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    # -- the contract -----------------------------------------------------------------------
    def fit(self, demos) -> "Learner":  # pragma: no cover - abstract
        raise NotImplementedError

    def predict(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def state_dict(self) -> dict[str, np.ndarray]:  # pragma: no cover - abstract
        raise NotImplementedError

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def is_fitted(self) -> bool:
        return getattr(self, "dim_", None) is not None

    def check_input(self, x) -> np.ndarray:
        """``x`` as an (n, d) float array, for ``predict``/``lyapunov`` to start with; raises
        NotFittedError before fit and ValueError on the wrong dimension, with a clear message."""
        dim = getattr(self, "dim_", None)
        if dim is None:
            raise NotFittedError(f"{type(self).__name__} is not fitted: call fit(demos) first")
        # the control loop's case, checked in as few Python operations as possible (it runs at 500 Hz)
        if type(x) is np.ndarray and x.dtype is _FLOAT64 and x.ndim == 2 and x.shape[1] == dim:
            return x
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != self.dim_:
            raise ValueError(f"{type(self).__name__} expects states of shape (n, {self.dim_}), got {x.shape}")
        return x

    # -- model files ------------------------------------------------------------------------
    def save(self, path) -> Path:
        """Write the fitted model atomically to ``path`` (.npz); returns the path."""
        if not self.is_fitted:
            raise NotFittedError(f"{type(self).__name__} is not fitted: nothing to save")
        state = {k: np.asarray(v) for k, v in self.state_dict().items()}
        for key, value in state.items():
            if value.dtype == object:
                raise TypeError(f"state {key!r} is an object array; model files hold plain arrays only")
        meta = {
            "format": FORMAT,
            "learner": self.name or type(self).__name__,
            "class": f"{type(self).__module__}:{type(self).__qualname__}",
            "params": _jsonable(self.get_params()),
            "dim": int(self.dim_),
            "versions": versions_for(type(self)),
        }
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {_META_KEY: np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **state}
        atomic_write(path, lambda f: np.savez(f, **payload))
        return path

    @classmethod
    def load(cls, path) -> "Learner":
        meta, state = read_model_file(path)
        learner = cls(**meta["params"])
        learner.load_state_dict(state)
        learner.dim_ = meta["dim"]
        return learner


def read_model_file(path) -> tuple[dict, dict[str, np.ndarray]]:
    """Header and arrays of a model file, without unpickling anything."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"model file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as npz:
            if _META_KEY not in npz.files:
                raise ModelFileError(f"model file {path} has no dsbench header; was it written by Learner.save?")
            meta = json.loads(npz[_META_KEY].tobytes().decode())
            state = {k: npz[k] for k in npz.files if k != _META_KEY}
    except ModelFileError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, UnicodeDecodeError, KeyError) as exc:
        raise ModelFileError(f"model file {path} is corrupted or not a dsbench model ({type(exc).__name__}: {exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ModelFileError(f"model file {path}: unknown format {meta.get('format') if isinstance(meta, dict) else meta!r}")
    for key in ("learner", "params", "dim"):
        if key not in meta:
            raise ModelFileError(f"model file {path}: header lacks {key!r}")
    return meta, state


def load_model(path) -> Learner:
    """Load any dsbench model file; the learner class comes from the registry, never the file."""
    from dsbench import registry

    meta, _ = read_model_file(path)
    try:
        cls = registry.learners().get(meta["learner"])
    except Exception as exc:
        raise ModelFileError(f"model file {path} needs learner {meta['learner']!r}: {exc}") from None
    try:
        return cls.load(path)
    except ModelFileError:
        raise
    except Exception as exc:
        raise ModelFileError(f"model file {path}: cannot restore {meta['learner']!r} ({type(exc).__name__}: {exc})") from None


def _jsonable(params: dict) -> dict:
    out = {}
    for key, value in params.items():
        if isinstance(value, np.generic):
            value = value.item()
        elif isinstance(value, tuple):
            value = list(value)
        json.dumps(value)  # raises TypeError on a parameter that cannot live in a model file
        out[key] = value
    return out


def is_choice(value, choices: tuple) -> bool:
    """Whether ``value`` is one of ``choices``, true and false by identity (1 == True in Python, and a learner
    that tests ``value is True`` would read 1 as neither)."""
    return any(value is c if isinstance(c, bool) or isinstance(value, bool) else value == c for c in choices)


def _choices_text(choices: tuple) -> str:
    """The choices as a run file writes them: "auto", true, false."""
    return ", ".join(json.dumps(c) for c in choices)


def _type_mismatch(value, default) -> str | None:
    """What ``value`` should be, judged by the type of ``default``; None when it fits (or no default says)."""
    if isinstance(default, bool):
        return None if isinstance(value, bool) else "true or false"
    if isinstance(default, numbers.Integral):
        return None if isinstance(value, numbers.Integral) and not isinstance(value, bool) else "an integer"
    if isinstance(default, numbers.Real):
        return None if isinstance(value, numbers.Real) and not isinstance(value, bool) else "a number"
    if isinstance(default, str):
        return None if isinstance(value, str) else "a string"
    if isinstance(default, (list, tuple)):
        if not isinstance(value, (list, tuple)):
            return "a list"
        bad = next((m for v in value if (m := _type_mismatch(v, default[0]))), None) if default else None
        return f"a list (each item {bad})" if bad else None
    return None
