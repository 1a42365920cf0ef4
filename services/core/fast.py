"""Per-tick numpy on the few-element arrays of one control tick, without the wrappers' cost.

On a 6-element array `np.clip` takes ~2.5 us, ~2 us of it in its Python wrapper (`_wrapfunc` -> `ndarray.clip` ->
`_methods._clip`), which then calls the ufunc `clip`. `clip` here is that ufunc itself: the same function, so the
same results, bit for bit, for float arrays with both bounds given (the only use here). `index` turns a run of
consecutive indices into a slice: a view instead of a gather (and, assigned to, a copy instead of a scatter)."""

from __future__ import annotations

import numpy as np
from numpy._core.umath import clip  # noqa: F401  (numpy >= 2, pyproject.toml)


def index(ix: np.ndarray) -> slice | np.ndarray:
    """`ix` (1-d, int) as a slice when its entries are consecutive and increasing, else as it is (an index array
    either way: a[index(ix)] holds what a[ix] holds)."""
    ix = np.asarray(ix)
    if ix.ndim == 1 and len(ix) and np.array_equal(ix, np.arange(ix[0], ix[0] + len(ix))):
        return slice(int(ix[0]), int(ix[0]) + len(ix))
    return ix
