"""The compiled small-body stepper: packs a :class:`~epcontrol.fem.dynamics.Dynamics` into the
flat arrays of :func:`epcontrol.fem.fast_step.interval` and hands the result back through
:meth:`Dynamics.import_state <epcontrol.fem.dynamics.Dynamics.import_state>` and the muscle states.
"""

from __future__ import annotations

import operator

import numpy as np

from . import assembly, fast_step
from . import step_rules as rules
from .fast_step import (FO_DT, IO_MD, MF_ALPHA, MF_COMMAND, MF_GAIN, MF_HPREV, MF_LH, MF_LT0, MF_LTLAST,
                        MF_TAU_ACT, MF_TAU_DEACT, MF_TD, MI_ACTDYN, MI_HAS_PREV, MI_HILL, MI_ISO, MI_LINE, MI_LK,
                        MI_LSIZE, MI_NROWS, MI_ROW0, OK)
from .kernels import ST_OFFSET, ST_RATE_D, ST_SR_D
from .loads import LoadSchedule


def _eligible(dyn):
    b = dyn.body
    if not assembly.COMPILED or len(b.geometry) != 1 or b.corner_check or getattr(b, "items", None):
        return None  # (assembled items, e.g. contact, are summed by the Assembler only)
    kern = b.assembler.compiled_path
    if kern is None or kern.tables[0].own:  # regions with their own fibre field: the Python integrator
        return None
    ff, _ = dyn.dofs.maps()
    if len(dyn.dofs.free) > dyn.dense_limit:
        return None
    for s in dyn.states.values():
        if type(s.region.material).__name__ not in ("DLMActive", "HillActive"):
            return None
        if not any(s.region is r for r in b.regions):
            return None
    return kern, ff


class FastStepper:
    """Runs :meth:`Dynamics.advance` intervals through :func:`epcontrol.fem.fast_step.advance`."""

    def __init__(self, dyn, kern, ff):
        self.dyn, self.kern, self.ff = dyn, kern, ff
        b, o = dyn.body, dyn.options
        geo = b.geometry[0]
        self.geo = geo
        nf = len(dyn.dofs.free)
        sel, idx, ptr, _ = ff
        rows = np.repeat(np.arange(nf), np.diff(ptr))
        # reverse Cuthill–McKee order of the free block: a narrow band for the Cholesky
        import scipy.sparse as sp
        from scipy.sparse.csgraph import reverse_cuthill_mckee

        perm = reverse_cuthill_mckee(sp.csr_matrix((np.ones(len(idx)), idx, ptr), shape=(nf, nf)),
                                     symmetric_mode=True).astype(np.int64)
        iperm = np.empty_like(perm)
        iperm[perm] = np.arange(nf)
        pr, pc = iperm[rows], iperm[idx]
        self.dsel, self.dflat = np.ascontiguousarray(sel, dtype=np.int64), (pr * nf + pc).astype(np.int64)
        self.free_perm = dyn.dofs.free[perm].astype(np.int64)
        bw = int(np.abs(pr - pc).max()) if len(rows) else 0
        low = pr >= pc  # the lower band W[c, r - c] = A[r, c] of the Cholesky
        self.bsel = self.dsel[low]
        self.bflat = (pc[low] * (bw + 1) + (pr[low] - pc[low])).astype(np.int64)
        am, af, gam, bet = o.coefficients
        nw = o.newton
        self.iopt = np.array([nw.max_iter, nw.max_line_search, o.max_cutbacks, int(o.predictor == "velocity"),
                              int(b.formulation == "mean_dilatation"), int(kern.tables[0].has_fibre), bw],
                             dtype=np.int64)
        ffloor = nw.atol * b.force_scale()
        uscale_min = max(np.abs(b.mesh.points).max(), 1e-12) * 1e-3
        self.fopt = np.array([o.dt, am, af, gam, bet, nw.rtol, nw.utol, nw.stagnation_rtol, ffloor, uscale_min])
        pat = b.assembler.pattern
        self.indptr, self.indices = pat.indptr.astype(np.int64), pat.indices.astype(np.int64)
        self.slots = pat.slots[0].astype(np.int64)
        self.free = dyn.dofs.free.astype(np.int64)
        self.pres = dyn.dofs.pres.astype(np.int64)
        self.Md, self.Cd = np.ascontiguousarray(dyn.M.data), np.ascontiguousarray(dyn.C.data)
        self.last: Observed | None = None
        self.names = list(dyn.states)
        tab = kern.tables[0]
        self.rows, self.nrows, self.pos = [], [], []
        for s in dyn.states.values():
            r = next(i for i, reg in enumerate(b.regions) if reg is s.region)
            sl = tab.rows[r]
            self.rows.append(sl.start)
            self.nrows.append(sl.stop - sl.start)
            self.pos.append(np.asarray(s.region.block_cells[0][0], dtype=np.int64))
        self.nrows_arr = np.array(self.nrows, dtype=np.int64)
        self.key = _key(dyn)
        # the per-muscle arrays of the compiled call, allocated once and refilled at every interval
        # (the write-back copies out of them); the static entries are set here
        n_m, nq = len(self.names), geo.element.n_qp
        maxr = max(self.nrows) if n_m else 1
        self.m_int0 = np.zeros((n_m, 9), dtype=np.int64)
        self.m_pos = np.zeros((n_m, maxr), dtype=np.int64)
        for m, s in enumerate(dyn.states.values()):
            self.m_int0[m, MI_ROW0], self.m_int0[m, MI_NROWS] = self.rows[m], self.nrows[m]
            self.m_int0[m, MI_ISO] = 0 if s.invariant == "I4" else 1
            self.m_int0[m, MI_HILL] = int(s.hill)
            self.m_pos[m, :self.nrows[m]] = self.pos[m]
        self.m_int = np.zeros_like(self.m_int0)
        self.m_flt = np.zeros((n_m, 10))
        self.sr, self.sr_prev, self.rate = (np.zeros((n_m, maxr, nq)) for _ in range(3))
        self.lbuf = np.zeros((n_m, 1, 2 * maxr * nq))
        self.ly_last, self.ly0 = np.zeros((n_m, 2 * maxr * nq)), np.zeros((n_m, 2 * maxr * nq))
        self.counters = np.zeros(5, dtype=np.int64)
        self.sec, self.means = np.empty(n_m), np.empty(n_m)
        self.no_unit, self.no_loads = np.zeros(b.n_dof), np.zeros((0, 3))
        # the kernel state rows left by the last interval and the region-state objects written
        # with them: while the regions hold exactly those objects, the rows are what
        # ``fill_states`` would write (so it is skipped)
        self._states_out, self._states_of = None, None

    def _state_objects(self) -> list:
        """The objects the kernel state rows are made of, flat: the regions list, then each
        region's state dict, its keys and its values (compared by identity)."""
        regions = self.dyn.body.regions
        objs: list = [regions]
        for r in regions:
            st = r.state
            objs.append(st)
            objs.extend(st)
            objs.extend(st.values())
        return objs

    def _kernel_states(self):
        """The kernel state rows of the current region states (the compiled call updates them)."""
        out, of = self._states_out, self._states_of
        self._states_out = self._states_of = None
        if out is not None:
            now = self._state_objects()
            if len(now) == len(of) and all(map(operator.is_, now, of)):
                return out
        self.kern.fill_states()
        return self.kern.tables[0].states.copy()

    def _pack(self, commands):
        """Fill the per-muscle arrays from the muscle states and ``commands`` (validated);
        [(command or None, λ* or None)] per muscle, or None when the state does not fit
        (a per-point threshold without a command)."""
        m_int, m_flt, sr, sr_prev, rate = self.m_int, self.m_flt, self.sr, self.sr_prev, self.rate
        m_int[...] = self.m_int0
        m_flt.fill(0.0)
        sr.fill(0.0)
        sr_prev.fill(0.0)
        rate.fill(0.0)
        states = self.dyn.states
        lines = [s.line for s in states.values() if s.line is not None]
        if lines:
            lsize = max(ln.size for ln in lines)
            if self.lbuf.shape[1] != lsize:
                self.lbuf = np.zeros((len(self.names), lsize, self.lbuf.shape[2]))
            self.lbuf.fill(0.0)
            self.ly_last.fill(0.0)
            self.ly0.fill(0.0)
        taken = []
        for m, (name, s) in enumerate(states.items()):
            mu = s.muscle
            c = commands.get(name) if commands else None
            nr = self.nrows[m]
            row = m_flt[m]
            m_int[m, MI_ACTDYN] = 1 if mu.activation_dynamics else 0
            if s.hill:
                if c is not None:
                    mu.validate(c)
                row[MF_COMMAND] = mu.command if c is None else float(c)
                row[MF_ALPHA] = s.activation
                taken.append((c, None))
            elif c is None:
                thr = s.region.state.get("threshold")
                if np.ndim(thr) != 0:
                    return None  # a per-point threshold without a command: the Python path
                row[MF_COMMAND] = float(thr)
                taken.append((c, None))
            else:
                lam = mu.state_value(c)  # λ* (validates c), written back on success
                row[MF_COMMAND] = lam
                taken.append((c, lam))
            m_int[m, MI_HAS_PREV] = int(s.sr_prev is not None)
            row[MF_TD] = s.td
            row[MF_TAU_ACT], row[MF_TAU_DEACT] = s.tau_act, s.tau_deact
            row[MF_HPREV] = s.h_prev if s.h_prev is not None else 0.0
            sr[m, :nr] = s.sr[0]
            if s.sr_prev is not None:
                sr_prev[m, :nr] = s.sr_prev[0]
            rate[m, :nr] = s.rate[0]
            if s.line is not None:
                ln = s.line
                n2 = ln.buffer.shape[1]
                m_int[m, MI_LINE], m_int[m, MI_LSIZE], m_int[m, MI_LK] = 1, ln.size, ln.k
                row[MF_LH], row[MF_LT0], row[MF_LTLAST] = ln.h, ln.t0, ln.t_last
                self.lbuf[m, :ln.size, :n2] = ln.buffer
                self.ly_last[m, :n2] = ln.y_last
                self.ly0[m, :n2] = ln.y0
        return taken

    def _write_back(self, taken, states):
        """Put the new muscle state into the MuscleState objects and their region states, as
        the Python integrator leaves them."""
        m_int, m_flt, sr, sr_prev, rate = self.m_int, self.m_flt, self.sr, self.sr_prev, self.rate
        for m, s in enumerate(self.dyn.states.values()):
            nr, r0 = self.nrows[m], self.rows[m]
            row = m_flt[m]
            st = s.region.state
            s.sr = [sr[m, :nr].copy()]
            s.sr_prev = [sr_prev[m, :nr].copy()]
            s.rate = [rate[m, :nr].copy()]
            s.h_prev = float(row[MF_HPREV])
            g = float(row[MF_GAIN])
            off = [states[r0:r0 + nr, :, ST_OFFSET].copy()]
            s.gain, s.offset = g, off
            st["stretch_rate_gain"] = g
            st["stretch_rate_offset"] = off
            c, lam = taken[m]
            if s.hill:
                s.activation = float(row[MF_ALPHA])
                st["activation"] = s.activation
            elif c is not None:
                st["threshold"] = lam
            if c is not None:
                s.muscle.command = float(c)
            if s.line is not None:
                ln = s.line
                n2 = ln.buffer.shape[1]
                ln.buffer[...] = self.lbuf[m, :ln.size, :n2]
                ln.k = int(m_int[m, MI_LK])
                ln.t_last = float(row[MF_LTLAST])
                ln.y_last = self.ly_last[m, :n2].copy()
                st["delayed_stretch"] = [states[r0:r0 + nr, :, ST_SR_D].copy()]
                st["delayed_stretch_rate"] = [states[r0:r0 + nr, :, ST_RATE_D].copy()]

    def run(self, t_end, commands, schedule, jump=False):
        """Advance to t_end; True on success (the Dynamics then holds the new state), False
        when a step failed after every cut-back or the state does not fit the compiled step
        (the Dynamics is then unchanged).  ``jump``: the commands jump at the current time
        (:meth:`Dynamics.jump_commands <epcontrol.fem.dynamics.Dynamics.jump_commands>`)."""
        dyn, b, kern = self.dyn, self.dyn.body, self.kern
        if jump and commands:
            if any(name not in dyn.states for name in commands):
                return False  # the Python path names the unknown muscle
            dyn.jump_commands(commands)  # (repeated by the Python path if this call fails: idempotent)
        self.last = None  # the quantities of the state this interval starts from: stale from here on
        geo, tab = self.geo, kern.tables[0]
        states = self._kernel_states()
        taken = self._pack(commands)
        if taken is None:
            return False
        if schedule is None:
            base_f, unit, loads = b.forces.ravel().copy(), self.no_unit, self.no_loads
        else:
            base_f, unit, loads = schedule.base.ravel().copy(), schedule.unit.ravel().copy(), schedule.loads
        st0 = dyn.export_state()
        u_n, v_n, a_n, fint_n, fext_n = st0.u, st0.v, st0.a, st0.fint, st0.fext
        counters = self.counters
        counters.fill(0)
        md = self.iopt[IO_MD] != 0
        fibres = b.fibres_qp[0]
        t, status, euler, sec_ok = fast_step.interval(  # (looked up here: benchmarks time it)
            u_n, geo.cells, geo.dNdX, geo.dV, fibres, tab.has_fibre, tab.cell_ptr, tab.entries, kern.codes,
            kern.pars, kern.vols, kern.active, states, md, self.m_pos, self.nrows_arr, self.sr, counters, self.sec,
            self.means,
            # advance's arguments
            st0.t, float(t_end), self.iopt, self.fopt, u_n, v_n, a_n, fint_n, fext_n, base_f, unit, loads, geo.cells,
            geo.dNdX, geo.dV, geo.V, fibres, tab.cell_ptr, tab.entries, kern.codes, kern.pars, kern.vols,
            kern.active, states, self.indptr, self.indices, self.slots, self.Md, self.Cd, self.free, self.free_perm,
            self.pres, b.bc_value, self.dsel, self.dflat, self.bsel, self.bflat, self.m_int, self.m_flt, self.m_pos,
            self.sr, self.sr_prev, self.rate, self.lbuf, self.ly_last, self.ly0, counters,
            st0.euler_steps, st0.restarts, rules.EULER_STEPS)
        if status != OK:
            return False
        if counters[0] == 0:
            self._states_out, self._states_of = states, self._state_objects()
            return True
        # --- hand back what the Python integrator would hold now
        st0.t, st0.euler_steps = t, int(euler)
        st0.restarts = st0.restarts[st0.restarts >= t - 1e-9 * self.fopt[FO_DT]]  # (due at t: kept)
        dyn.import_state(st0, steps=counters[0], iterations=counters[1], cutbacks=counters[2], retries=counters[4])
        if schedule is not None:
            b.forces[...] = fext_n.reshape(-1, 3)
        self._write_back(taken, states)
        if sec_ok:
            self.last = Observed(dyn, dict(zip(self.names, self.sec.tolist())),
                                 dict(zip(self.names, self.means.tolist())))
        self._states_out, self._states_of = states, self._state_objects()
        return True


class Observed:
    """What :func:`~epcontrol.fem.fast_step.interval` computed of the state it ended in, for the observation (same laws
    and summation order as the numpy path): ``sections`` {muscle: Σ_q P_xX dV (N·m)} and
    ``stretches`` {muscle: volume-mean fibre stretch}; :meth:`current` while that state is the
    Dynamics' own (the stepper's ``last``)."""

    __slots__ = ("u", "u_copy", "n_steps", "sections", "stretches", "sr")

    def __init__(self, dyn, sections: dict, stretches: dict):
        self.u = dyn.body.u
        self.u_copy = self.u.copy()
        self.n_steps = dyn.n_steps
        self.sections, self.stretches = sections, stretches
        self.sr = [s.sr for s in dyn.states.values()]

    def current(self, dyn) -> bool:
        """True while the body's displacement and the step count are those it was made for."""
        u = dyn.body.u
        return u is self.u and self.n_steps == dyn.n_steps and bool((u == self.u_copy).all())

    def stretches_current(self, dyn) -> bool:
        """True while, besides :meth:`current`, every muscle state holds the stretch it was made for."""
        return all(map(operator.is_, (s.sr for s in dyn.states.values()), self.sr))


def observed(dyn) -> Observed | None:
    """The :class:`Observed` of the last compiled interval while it is current, else None."""
    st = dyn.stepper
    o = st.last if st else None
    return o if o is not None and o.current(dyn) else None


def fast_advance(dyn, t_end, commands, forces, jump=False) -> bool:
    """Run ``dyn.advance(t_end, commands=commands, forces=forces)`` compiled when the body and
    the arguments allow it (``commands`` a dict or None, ``forces`` None or a
    :class:`LoadSchedule`); True if done, False if the caller must use the Python path."""
    if not (commands is None or isinstance(commands, dict)):
        return False
    if not (forces is None or isinstance(forces, LoadSchedule)):
        return False
    st = dyn.stepper
    if st is False:
        return False
    dyn.dofs.maps()
    if st is None:
        from .kernel_assembler import announce_compile

        announce_compile((fast_step.interval,))
    if st is None or st.key != _key(dyn):
        el = _eligible(dyn)
        if el is None:
            dyn.stepper = False
            return False
        st = dyn.stepper = FastStepper(dyn, *el)
    return st.run(t_end, commands, forces, jump)


def _key(dyn):
    kern = dyn.body.assembler.compiled_path
    return (dyn.dofs.key, id(dyn.body.assembler.pattern), None if kern is None else kern._key)
