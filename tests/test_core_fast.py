"""locoman.core.fast: the per-tick helpers give what the numpy calls they stand for give, bit for bit."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from locoman.core.fast import clip, index

_floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


@given(x=hnp.arrays(np.float64, st.integers(1, 8), elements=_floats),
       lo=st.floats(-10, 0, allow_nan=False), span=st.floats(0, 20, allow_nan=False), seed=st.integers(0, 2**16))
def test_clip_is_np_clip_bit_for_bit_nan_and_signed_zeros_included(x, lo, span, seed):
    rng = np.random.default_rng(seed)
    lo_a = lo - rng.random(x.shape)  # per-element bounds, as the drives pass them
    hi_a = lo_a + span
    for a, b in ((lo_a, hi_a), (-np.abs(lo_a), np.abs(lo_a)), (np.full(x.shape, -0.0), np.full(x.shape, 0.0))):
        want, got = np.clip(x, a, b), clip(x, a, b)
        assert got.dtype == want.dtype and got.shape == want.shape
        assert np.array_equal(got.view(np.int64), want.view(np.int64))  # the same bits (NaN payloads, -0.0)
        out, ref = x.copy(), x.copy()  # in place, as np.clip in place
        clip(out, a, b, out=out)
        np.clip(ref, a, b, out=ref)
        assert np.array_equal(out.view(np.int64), ref.view(np.int64))


@given(ix=st.lists(st.integers(0, 30), min_size=1, max_size=12))
def test_index_is_a_slice_exactly_when_the_indices_run_on_and_selects_the_same_entries(ix):
    a = np.arange(40.0) * 1.5
    ix = np.array(ix)
    got = index(ix)
    runs_on = bool(np.all(np.diff(ix) == 1))
    assert isinstance(got, slice) == runs_on
    assert np.array_equal(a[got], a[ix])
    b, c = a.copy(), a.copy()
    b[got] = -1.0
    c[ix] = -1.0
    assert np.array_equal(b, c)
