"""The one rule for what a map grid may hold, shared by the simulator and the map loaders."""

from __future__ import annotations

import numpy as np


def as_bool(grids: np.ndarray, name: str, error: type[ValueError] = ValueError) -> np.ndarray:
    """``grids`` (one map or a stack) as bool, accepting 0/1 numbers and nothing else.

    A grid read from text or an image may hold 0 and 1 as numbers; any other
    value (2, 0.5, NaN) is refused rather than thresholded, which would hide
    a wrong conversion (NaN would read as free).

    Raises:
        ValueError: (or the ``error`` subclass given; the map loaders pass
            their MapError) naming ``name`` and the first value that is not 0 or 1.
    """
    if grids.dtype == bool:
        return grids
    if grids.dtype.kind not in "iuf" or not np.isin(grids, (0, 1)).all():
        odd = grids.reshape(-1)[~np.isin(grids.reshape(-1), (0, 1))][:1] if grids.dtype.kind in "iuf" else []
        found = f" (for example {odd[0].item()!r})" if len(odd) else ""
        raise error(
            f"map {name!r}: grid has dtype {grids.dtype} with values other than 0 and 1{found}; "
            "a map must be bool (True = free) or hold only 0 and 1"
        )
    return grids.astype(bool)
