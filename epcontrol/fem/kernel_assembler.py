"""The body's material table for the compiled kernels and the assembler that calls them.

:class:`KernelAssembler` lays a body's regions out as the kernels' material table (one parameter
row per region, packed by each material's :class:`~epcontrol.fem.materials.base.Packing`; one state
row per region cell and quadrature point, :func:`fill_state`) and assembles residual and tangent
through :func:`~epcontrol.fem.kernels.assemble_block`, serially or in parallel batches
(``EPCONTROL_FE_THREADS=1``); :func:`announce_compile` says once when the kernels compile.
"""

from __future__ import annotations

import os

import numba
import numpy as np

from .. import jit
from ..errors import InvertedElementError
from ..jit import njit
from .kernels import (CODES, N_PAR, N_STATE, ST_ACTIVATION, ST_DELAYED, ST_GAIN, ST_OFFSET, ST_RATE_D, ST_SR_D,
                      ST_THRESHOLD, assemble_block, cell_element, cell_work, compiled_layout)
from .materials import BlemkerFibre, CriscioneShear, DLMActive, GaussianFibre, HillActive, MooneyRivlin
from .region_state import region_state_for_block

_jit_parallel = njit(fastmath=False, nogil=True, parallel=True)
#: cells per parallel work item of :func:`assemble_block_parallel`
PARALLEL_BATCH = 16


@_jit_parallel
def assemble_block_parallel(u, cells, dNdX, dV, V, fibres, has_fibre, cell_ptr, entries, codes, pars, vols, active,
                            states, md, tangent, passive_only, f, data, slots, bad, chunk, nt):
    """:func:`assemble_block` with the element vectors and matrices of ``chunk`` cells at a time
    computed in parallel (batches of :data:`PARALLEL_BATCH` cells, each with its own work arrays,
    handed out one at a time to the ``nt`` numba threads: a thread slowed by a busy core takes
    fewer), then scattered serially in cell order: the same arithmetic per cell and the same
    order of the additions, so the result equals the serial one bit for bit."""
    nc, nq, nn, _ = dNdX.shape
    ne = 3 * nn
    fe_all = np.empty((chunk, ne))
    Ke_all = np.empty((chunk if tangent else 1, ne, ne))
    ok_all = np.empty(chunk, dtype=np.bool_)
    n_bad = 0
    per = PARALLEL_BATCH
    for c0 in range(0, nc, chunk):
        c1 = min(c0 + chunk, nc)
        for t in numba.prange((c1 - c0 + per - 1) // per):
            wb = cell_work(nq, nn, entries.shape[0])
            lo = c0 + t * per
            hi = min(lo + per, c1)
            for c in range(lo, hi):
                k = c - c0
                ok_all[k] = cell_element(u, cells, dNdX, dV, V, fibres, has_fibre, cell_ptr, entries, codes, pars, vols,
                                         active, states, md, tangent, passive_only, c, fe_all[k],
                                         Ke_all[k if tangent else 0], wb)
        for c in range(c0, c1):
            k = c - c0
            if not ok_all[k]:
                bad[c] = True
                n_bad += 1
                continue
            for an in range(nn):
                for i in range(3):
                    f[3 * cells[c, an] + i] += fe_all[k, 3 * an + i]
            if not tangent:
                continue
            base = c * ne * ne
            for x in range(ne):
                for y in range(ne):
                    data[slots[base + x * ne + y]] += Ke_all[k, x, y]
    return n_bad



#: {law class: its coefficients method}, taken at import: a law whose method is replaced later
#: (a test breaking it on purpose) goes through the numpy path
_KNOWN = {cls: cls.coefficients for cls in (MooneyRivlin, BlemkerFibre, CriscioneShear, DLMActive, HillActive,
                                            GaussianFibre)}


def _known():
    return _KNOWN


def material_row(material):
    """(code, parameters (N_PAR,), (K, kind) of U(J), active flag) of a law, or None if the
    kernels do not know it (the body then keeps the numpy assembler)."""
    name = type(material).__name__
    known = _known()
    if type(material) not in known or type(material).coefficients is not known[type(material)]:
        return None  # a law the kernels do not know (or one patched at run time)
    check_layout()
    m = material
    par = m.packing.row(m, N_PAR)
    vol = m.volumetric
    v = (0.0, 0.0) if vol is None or vol.K == 0.0 else (vol.K, float(vol.kind_code))
    return CODES[name], par, v, 1 if m.active else 0


_layout_checked = []


def check_layout():
    """Raise unless the compiled kernels read the rows where the materials' packings put the
    numbers (once per process): the positions are constants frozen into the compiled kernels, so
    a packing changed without a new cache key (:data:`epcontrol.jit.FROZEN_INTO_COMPILED`) would
    leave them reading the old positions."""
    if not _layout_checked:
        if tuple(compiled_layout()) != tuple(getattr(compiled_layout, "py_func", compiled_layout)()):
            raise RuntimeError("the cached compiled kernels read other parameter positions than the materials' "
                               "packings: a packing changed outside the cache key (epcontrol.jit.FROZEN_INTO_COMPILED); "
                               "delete the cache folder epcontrol.jit.cache_dir() to recompile them")
        _layout_checked.append(True)


def fill_state(material, st, n, nq, out):
    """Write the kernel state rows (n, nq, N_STATE) of one region's block state ``st``."""
    name = type(material).__name__
    if name == "DLMActive":
        if "threshold" not in st:
            raise ValueError("DLMActive needs state['threshold'] (λ*, m)")
        out[..., ST_THRESHOLD] = np.broadcast_to(np.asarray(st["threshold"], dtype=float), (n, nq))
    elif name in ("HillActive", "GaussianFibre"):
        if "activation" not in st:
            raise ValueError(f"{name} needs state['activation']" + (" (α in [0, 1])" if name == "HillActive" else ""))
        out[..., ST_ACTIVATION] = np.broadcast_to(np.asarray(st["activation"], dtype=float), (n, nq))
        if name == "GaussianFibre":
            return
    else:
        return
    if "stretch_rate_gain" in st:
        out[..., ST_GAIN] = np.broadcast_to(np.asarray(st["stretch_rate_gain"], dtype=float), (n, nq))
        out[..., ST_OFFSET] = np.broadcast_to(np.asarray(st.get("stretch_rate_offset", 0.0), dtype=float), (n, nq))
    else:
        out[..., ST_GAIN] = 0.0
        out[..., ST_OFFSET] = np.broadcast_to(np.asarray(st.get("stretch_rate", 0.0), dtype=float), (n, nq))
    if name == "DLMActive" and "delayed_stretch" in st:
        out[..., ST_SR_D] = np.broadcast_to(np.asarray(st["delayed_stretch"], dtype=float), (n, nq))
        if "delayed_stretch_rate" in st:
            out[..., ST_DELAYED] = 1.0
            out[..., ST_RATE_D] = np.broadcast_to(np.asarray(st["delayed_stretch_rate"], dtype=float), (n, nq))
        else:
            out[..., ST_DELAYED] = 2.0
    else:
        out[..., ST_DELAYED] = 0.0


class BlockTable:
    """Per block: the laws covering each cell ((region, state row, fibre row) triples, CSR by
    cell) and the state rows of every region (``rows[r]`` = slice of region r's cells in this
    block).

    Fibre rows: row c (< n_cells) is cell c of the body's field; a region with its own field
    (:meth:`~epcontrol.fem.body.Body.add_material` ``fibres=``) has rows n_cells + its state
    rows.  Within a cell the triples are ordered by fibre row (stable), so the laws on one
    direction form one run of :func:`cell_response`."""

    def __init__(self, body, bi):
        geo = body.geometry[bi]
        nc, nq = geo.n_cells, geo.element.n_qp
        per_cell = [[] for _ in range(nc)]
        self.rows = []
        self.own = []  # (region index, its rows) of the regions with their own fibre field
        row = 0
        for r, region in enumerate(body.regions):
            pos, _ = region.block_cells[bi]
            self.rows.append(slice(row, row + len(pos)))
            own = region.material.uses_fibres and getattr(region, "fibres_qp", None) is not None
            if own and len(pos):
                self.own.append((r, slice(row, row + len(pos))))
            for k, c in enumerate(pos):
                per_cell[int(c)].append((r, row + k, nc + row + k if own else int(c)))
            row += len(pos)
        self.n_rows = max(row, 1)
        self.cell_ptr = np.zeros(nc + 1, dtype=np.int64)
        self.cell_ptr[1:] = np.cumsum([len(p) for p in per_cell])
        self.entries = np.array([e for p in per_cell for e in sorted(p, key=lambda t: t[2])],
                                dtype=np.int64).reshape(-1, 3)
        self.has_fibre = any(region.material.uses_fibres for region in body.regions)
        self.states = np.zeros((self.n_rows, nq, N_STATE))
        self.nq = nq
        self._fib = None
        if self.own:
            self._fib = np.zeros((nc + self.n_rows, nq, 3))
            for r, sl in self.own:
                region = body.regions[r]
                self._fib[nc + sl.start:nc + sl.stop] = region.fibres_qp[bi][region.block_cells[bi][0]]

    def fibres(self, body, bi):
        """The fibre rows of the kernels: the body's field, then the regions' own fields."""
        if self._fib is None:
            return body.fibres_qp[bi]
        nc = body.geometry[bi].n_cells
        self._fib[:nc] = body.fibres_qp[bi]
        return self._fib


def _regions_key(body):
    return tuple((id(r), id(r.material), id(r.block_cells)) for r in body.regions)


#: parallel element matrices for large blocks, on with EPCONTROL_FE_THREADS=1 (thread count:
#: NUMBA_NUM_THREADS); bit-identical to the serial kernel.  Off by default: on a shared 2-core
#: machine (load 3-5) the threaded kernel was 0.7-0.9x the serial one (benchmarks/RESULTS.md)
THREADS = os.environ.get("EPCONTROL_FE_THREADS", "0") not in ("0", "") and numba.config.NUMBA_NUM_THREADS > 1
PARALLEL_MIN_CELLS = 2048
PARALLEL_CHUNK = 1024


class KernelAssembler:
    """Residual and tangent of a body by the compiled kernels (same contract as
    :meth:`epcontrol.fem.assembly.Assembler.internal_forces`)."""

    def __init__(self, body, pattern, *, threads: bool | None = None):
        self.body = body
        self.pattern = pattern
        self._key = None
        #: element matrices in parallel (:func:`assemble_block_parallel`) for blocks of at least
        #: :data:`PARALLEL_MIN_CELLS` cells; None: :data:`THREADS`
        self.threads = THREADS if threads is None else bool(threads)
        announce_compile()

    def supported(self) -> bool:
        self._refresh()
        return self._ok

    def _refresh(self):
        body = self.body
        key = (_regions_key(body), body.formulation)
        if key == self._key:
            return
        rows = [material_row(r.material) for r in body.regions]
        self._ok = all(x is not None for x in rows)
        if self._ok:
            n = len(rows)
            self.codes = np.array([x[0] for x in rows], dtype=np.int64).reshape(n)
            self.pars = np.array([x[1] for x in rows]).reshape(n, N_PAR)
            self.vols = np.array([x[2] for x in rows]).reshape(n, 2)
            self.active = np.array([x[3] for x in rows], dtype=np.int64).reshape(n)
            self.tables = [BlockTable(body, bi) for bi in range(len(body.geometry))]
        self._key = key

    def fill_states(self):
        """Write every region's current state into the block tables."""
        body = self.body
        for bi, tab in enumerate(self.tables):
            for r, region in enumerate(body.regions):
                pos, sel = region.block_cells[bi]
                if len(pos) == 0 or not region.material.active:
                    continue
                st = region_state_for_block(region.state, sel, bi, tab.nq)
                fill_state(region.material, st, len(pos), tab.nq, tab.states[tab.rows[r]])

    def internal_forces(self, u, *, tangent=True, passive_only=False):
        self._refresh()
        body = self.body
        n_dof = 3 * body.mesh.n_nodes
        f = np.zeros(n_dof)
        data = np.zeros(self.pattern.nnz) if tangent else np.zeros(0)
        u = np.ascontiguousarray(np.asarray(u, dtype=float).reshape(-1, 3))
        self.fill_states()
        md = body.formulation == "mean_dilatation"
        bad_all = []
        for bi, geo in enumerate(body.geometry):
            tab = self.tables[bi]
            bad = np.zeros(geo.n_cells, dtype=np.bool_)
            args = (u, geo.cells, geo.dNdX, geo.dV, geo.V, tab.fibres(body, bi), tab.has_fibre, tab.cell_ptr,
                    tab.entries, self.codes, self.pars, self.vols, self.active, tab.states, md, tangent, passive_only,
                    f, data, self.pattern.slots[bi], bad)
            if self.threads and geo.n_cells >= PARALLEL_MIN_CELLS:
                prev = numba.set_parallel_chunksize(1)  # dynamic: one batch at a time per thread
                try:
                    n_bad = assemble_block_parallel(*args, PARALLEL_CHUNK, numba.get_num_threads())
                finally:
                    numba.set_parallel_chunksize(prev)
            else:
                n_bad = assemble_block(*args)
            if n_bad:
                bad_all.append(np.nonzero(bad)[0] + geo.offset)
        if bad_all:
            raise InvertedElementError("inverted element (det F <= 0)", cells=np.concatenate(bad_all))
        return f, (self.pattern.matrix(data) if tangent else None)


# ----------------------------------------------------------------------------------------
# First use: say so once when the kernels are compiled rather than loaded from the cache
# ----------------------------------------------------------------------------------------

_ANNOUNCED = False
_CHECKED: set = set()


def announce_compile(dispatchers=None):
    """Print "compiling FE kernels…" (stderr) once per process when a compiled FE kernel about
    to run (``dispatchers``; default: the element kernel) is not in the cache of compiled code
    (:mod:`epcontrol.jit`: first run after installing or changing a compiled source, or no
    writable cache; compiling then takes tens of seconds)."""
    global _ANNOUNCED
    if _ANNOUNCED or numba.config.DISABLE_JIT:
        return
    todo = [d for d in (dispatchers or (assemble_block,)) if id(d) not in _CHECKED]
    _CHECKED.update(id(d) for d in todo)
    if any(jit.cached(d) is False for d in todo):
        import sys

        _ANNOUNCED = True
        how = "once; numba caches them" if jit.cache_dir() is not None else "in memory: no writable cache"
        print(f"compiling FE kernels… ({how})", file=sys.stderr, flush=True)
