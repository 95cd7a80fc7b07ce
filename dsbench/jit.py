"""numba kernels compiled once per machine, not once per process.

``cache=True`` keeps each compiled kernel on disk: next to its source (``__pycache__``), or in
``NUMBA_CACHE_DIR``, or in the user's cache folder (``~/.cache/numba``) when the install is read-only.
Where none of them is writable numba refuses ``cache=True`` at import; :func:`njit_cached` then
compiles in every process instead, with one warning, rather than making dsbench unimportable.
"""

from __future__ import annotations

import warnings

import numba


def njit_cached(**options):
    """``numba.njit(cache=True, **options)``, falling back to an uncached ``njit`` (see the module)."""

    def wrap(fn):
        try:
            return numba.njit(cache=True, **options)(fn)
        except RuntimeError as exc:  # "cannot cache function ...: no locator available for file ..."
            warnings.warn(f"{exc}; it is compiled again in every process (set NUMBA_CACHE_DIR to a writable folder)",
                          RuntimeWarning, stacklevel=2)
            return numba.njit(**options)(fn)

    return wrap
