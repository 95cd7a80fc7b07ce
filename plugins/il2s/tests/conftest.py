"""What every IL2S test shares."""

import pytest

from dsbench_il2s.learner import IL2S


@pytest.fixture(autouse=True)
def _fits_without_the_warp_fallback(request, monkeypatch):
    """The tests' fits are a few epochs long and reproduce the demos poorly by construction, so each would call
    ``warp_fallback``'s second, warped fit; unless a test is about that fallback (test_il2s_fallback.py), its
    fits default to none, so that they test what they name, at the cost of one fit."""
    if request.module.__name__.rsplit(".", 1)[-1] != "test_il2s_fallback":
        monkeypatch.setitem(IL2S.__init__.__kwdefaults__, "warp_fallback", 0.0)
