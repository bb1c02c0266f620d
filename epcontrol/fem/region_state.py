"""A region's state (threshold, activation, stretch history, ...) sliced to one cell block: the
per-block view the assemblers, the compiled kernels and the analysis read."""

from __future__ import annotations

import numpy as np


def region_state_for_block(state: dict, sel: np.ndarray, block_index: int, nq: int) -> dict:
    """Slice a region's state to the region cells that lie in one block.

    A state value is a scalar, an array over the region's cells (n_region_cells,) or
    (n_region_cells, 1), or a list with one (n_cells_in_block, nq) array per block.
    """
    out = {}
    for k, v in state.items():
        if isinstance(v, list):
            out[k] = v[block_index]
        else:
            a = np.asarray(v, dtype=float)
            if a.ndim == 0:
                out[k] = a
            else:
                a = a[sel]
                out[k] = a[:, None] if a.ndim == 1 else a
    return out
