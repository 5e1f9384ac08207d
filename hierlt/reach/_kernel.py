"""The compiled reach step (numba): :mod:`hierlt.reach.engine` on blocks of boxes.

One generic kernel for every model: a model is data, three tapes of numbered
operations (:class:`hierlt.reach.kernel.ReachKernel`): the interval
extension ``F`` of ``f``, the interval Jacobian entries, and the point code
of each ``f_i``. So the kernel is compiled once per machine, not per model.

Every function repeats, for one box, the floating-point operations of the
numpy reference (:mod:`hierlt.reach.engine`, :mod:`hierlt.reach.integrator`)
in the same order, and each box is computed alone: the a priori enclosure,
the Jacobian cases and the validity check box by box, the integration on a
block of up to :data:`BLOCK` boxes at once (the point tape then runs one
operation on the whole block). The answer is the reference's to the last
bit where numba's libm and numpy agree (:mod:`hierlt.reach._tapes`), and
does not depend on the block or the thread a box is computed in.

Status of a box: 0 done, 1 handed back to the numpy reference (a box on
which ``f`` itself has no finite bound: the reference raises the
:class:`~hierlt.errors.DomainError`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hierlt.reach._tapes import _INF, HOT, OPTS, _down, _interval, _max, _min, _point, _up

_I64 = np.int64  # a count passed on: typed int64, not as a literal (one compilation, not one per constant)

#: boxes integrated together (a block of the batch)
BLOCK = 128
#: positions in the configuration array ``cfg`` (hierlt.reach.kernel.ReachKernel)
(C_TAU, C_RTOL, C_ATOL, C_STEPS, C_MAX_STEPS, C_SUBSTEPS, C_ROUND, C_PICARD_ITERS,
 C_PICARD_INFLATE, C_ROUNDS, C_GLOBAL, C_SPLITS, C_JAC_REL, C_JAC_ABS, C_MARGIN) = range(15)


#: positions in the model tuple ``m`` (hierlt.reach.kernel.ReachKernel): the F tape (code,
#: param, outputs), the Jacobian tape, the point tape (code, param, start, stop, out); the
#: off-diagonal Jacobian entries on states (zent, zptr) and on disturbances (dent, dptr);
#: the states the Jacobian depends on, as a mask and as indices (jac_rows, jac_idx: the
#: integration tracks their hull), and those F depends on (f_rows); D (dl, dh) and the
#: state space (zl, zh); the states and disturbances each f_i's point code reads (indices,
#: start of each i's; hierlt.reach.kernel._reads)
(M_FCODE, M_FPAR, M_FOUT, M_JCODE, M_JPAR, M_JOUT, M_PCODE, M_PPAR, M_PSTART, M_PSTOP, M_POUT,
 M_ZENT, M_ZPTR, M_DENT, M_DPTR, M_JAC_ROWS, M_JAC_IDX, M_F_ROWS, M_DL, M_DH, M_ZL, M_ZH,
 M_ZREAD, M_ZRPTR, M_DREAD, M_DRPTR) = range(26)

#: positions in the scratch tuple ``w`` of one call (:func:`_workspace`): the F tape's
#: values and the a priori enclosure's (n,) arrays; the cases' own and alpha (E, B); the
#: Jacobian tape's values and its (n,) arguments; c (n, B), the point tape (kp, B) and its
#: two results; the integrator's stages and their sum; the step doubling's columns; the
#: level's inputs, states and results
(W_FVLO, W_FVHI, W_FLO, W_FHI, W_CLO, W_CHI, W_NLO, W_NHI, W_OWN, W_ALPHA, W_JVLO, W_JVHI,
 W_ALO, W_AHI, W_C, W_V, W_RES, W_K, W_TMP, W_YS, W_US, W_K0, W_COARSE, W_FINE, W_TOL, W_HLO,
 W_HHI, W_POS, W_Y0, W_UC, W_ACT, W_BAD, W_YLO, W_YHI, W_HL, W_HH, W_CONV) = range(37)

# ------------------------------------------------------------ the reach step
# Boxes are rows of (B, n) arrays in the per-box parts, columns of (rows, B) arrays in the
# integration, which runs on a block of boxes at once.
@njit(**HOT)
def _args(vlo, vhi, lo, hi, u, dl, dh):
    """Interval tape arguments: the box, the input (a point) and ``D``."""
    n, p = lo.shape[0], u.shape[0]
    for j in range(n):
        vlo[j], vhi[j] = lo[j], hi[j]
    for j in range(p):
        vlo[n + j] = vhi[n + j] = u[j]
    for j in range(dl.shape[0]):
        vlo[n + p + j], vhi[n + p + j] = dl[j], dh[j]


@njit(**HOT)
def _bounds(code, par, out, lo, hi, u, dl, dh, vlo, vhi, flo, fhi):
    """A tape's outputs over a box into ``flo, fhi``: ``F(B, u, D)`` for the F tape
    (``ReachSystem._field_bounds``)."""
    _args(vlo, vhi, lo, hi, u, dl, dh)
    _interval(code, par, lo.shape[0] + u.shape[0] + dl.shape[0], vlo, vhi)
    for i in range(out.shape[0]):
        flo[i], fhi[i] = vlo[out[i]], vhi[out[i]]


@njit(**HOT)
def _image(x0lo, x0hi, flo, fhi, h, nlo, nhi):
    """``X0 + [0, h] [flo, fhi]``, outward rounded (``ReachSystem._image``)."""
    for i in range(x0lo.shape[0]):
        nlo[i] = _down(_down(_min(flo[i], 0.0) * h) + x0lo[i])
        nhi[i] = _up(_up(_max(fhi[i], 0.0) * h) + x0hi[i])


@njit(**HOT)
def _enclose(lo, hi, u, h, f, w, iters, inflate, elo, ehi):
    """Interval Picard iteration (``ReachSystem._enclose``); True if ``[elo, ehi]`` encloses.

    ``f = (code, param, outputs, f_rows, dl, dh)``: the F tape, the states F
    depends on, ``D``; ``w``: six scratch arrays (n,) and the tape's two.
    """
    code, par, out, f_rows, dl, dh = f
    flo, fhi, clo, chi, nlo, nhi, vlo, vhi = w
    n = lo.shape[0]
    _bounds(code, par, out, lo, hi, u, dl, dh, vlo, vhi, flo, fhi)
    _image(lo, hi, flo, fhi, h, clo, chi)
    for i in range(n):
        tiny = 1e-12 * (1.0 + abs(clo[i]) + abs(chi[i]))
        clo[i] -= tiny
        chi[i] += tiny
    changed = True
    for it in range(iters):
        if changed:
            _bounds(code, par, out, clo, chi, u, dl, dh, vlo, vhi, flo, fhi)
        _image(lo, hi, flo, fhi, h, nlo, nhi)
        inside, finite = True, True
        for i in range(n):
            inside &= nlo[i] > clo[i] and nhi[i] < chi[i]
            finite &= np.isfinite(nlo[i]) and np.isfinite(nhi[i])
        if inside:
            for i in range(n):
                elo[i], ehi[i] = nlo[i], nhi[i]
            return True
        if not finite:
            return False
        changed = False
        scale = inflate * (1 + it)
        for i in range(n):
            if not (nlo[i] > clo[i] and nhi[i] < chi[i]):
                eps = scale * (_max(chi[i], nhi[i]) - _min(clo[i], nlo[i]))
                eps += 1e-12 * (1.0 + abs(nlo[i]) + abs(nhi[i]))
                clo[i] = _min(clo[i], nlo[i]) - eps
                chi[i] = _max(chi[i], nhi[i]) + eps
                changed |= f_rows[i]
    return False


@njit(**HOT)
def _context(jlo, jhi, u, j, w, own, alpha, c, col):
    """Cases C1-C4 (``ReachSystem._context``) of one box into column ``col`` of the
    block's own (E, B), alpha (E, B) and c (n, B); True if a bound is not finite.

    ``j = (code, param, outputs, dent, dptr, jac_rows, dl, dh)``: the Jacobian
    tape, the d-entries, the states the entries depend on, ``D``; ``w``: the
    tape's two scratch arrays and two (n,).
    """
    code, par, out, dent, dptr, jac_rows, dl, dh = j
    vlo, vhi, alo, ahi = w
    n = jlo.shape[0]
    for i in range(n):
        alo[i] = jlo[i] if jac_rows[i] else 0.0
        ahi[i] = jhi[i] if jac_rows[i] else 0.0
    _args(vlo, vhi, alo, ahi, u, dl, dh)
    _interval(code, par, n + u.shape[0] + dl.shape[0], vlo, vhi)
    bad = False
    for e in range(out.shape[0]):
        a, b = vlo[out[e]], vhi[out[e]]
        bad |= not (np.isfinite(a) and np.isfinite(b))
        o = a + b >= 0
        own[e, col] = 1.0 if o else 0.0
        alpha[e, col] = _max(-a, 0.0) if o else _max(b, 0.0)
    nz = out.shape[0] - dent.shape[0]
    for i in range(n):
        s = 0.0
        for e in range(dptr[i], dptr[i + 1]):
            if alpha[nz + e, col] > 0:
                k = dent[e, 1]
                s = s + alpha[nz + e, col] * (dh[k] - dl[k])
        c[i, col] = s
    return bad


@njit(**HOT)
def _rows(src, i, dst, j, nb):
    """``dst[j, :nb] = src[i, :nb]`` (a slice assignment may allocate a copy)."""
    for t in range(nb):
        dst[j, t] = src[i, t]


@njit(**HOT)
def _field(y, nb, u, m, w, out, k0, known):
    """The duplicated field ``h`` (``ReachSystem._field``) of columns ``[0, nb)``: y (2n, B)
    -> out (2n, B), with the context of :func:`_context` and the inputs u (p, B).

    With ``known``, the rows of an ``f_i`` that reads no state are copied from ``k0``,
    the field at the start of this solve: such an ``f_i`` has no state in its
    expression, so no off-diagonal entry either, and its rows depend only on the
    inputs, ``D`` and the cases, which the solve holds fixed.
    """
    pcode, ppar, pstart, pstop, pout = (m[M_PCODE], m[M_PPAR], m[M_PSTART], m[M_PSTOP],
                                        m[M_POUT])
    zent, zptr, dent, dptr, dl, dh = (m[M_ZENT], m[M_ZPTR], m[M_DENT], m[M_DPTR], m[M_DL],
                                      m[M_DH])
    zread, zrptr, dread, drptr = m[M_ZREAD], m[M_ZRPTR], m[M_DREAD], m[M_DRPTR]
    own, alpha, c, v, res = w[W_OWN], w[W_ALPHA], w[W_C], w[W_V], w[W_RES]
    n, p, q, nz = pout.shape[0], u.shape[0], dl.shape[0], zent.shape[0]
    nsym = n + p + q
    for j in range(p):
        _rows(u, j, v, n + j, nb)
    for i in range(n):
        if known and zrptr[i] == zrptr[i + 1]:
            _rows(k0, i, out, i, nb)
            _rows(k0, n + i, out, n + i, nb)
            continue
        for half in range(2):
            mine, other = (0, n) if half == 0 else (n, 0)
            for r in range(zrptr[i], zrptr[i + 1]):  # the states f_i reads
                _rows(y, mine + zread[r], v, zread[r], nb)
            for e in range(zptr[i], zptr[i + 1]):
                j = zent[e, 1]
                for t in range(nb):
                    if own[e, t] == 0.0:
                        v[j, t] = y[other + j, t]
            for r in range(drptr[i], drptr[i + 1]):  # and the disturbances
                k = dread[r]
                d = dl[k] if half == 0 else dh[k]
                for t in range(nb):
                    v[n + p + k, t] = d
            for e in range(dptr[i], dptr[i + 1]):
                k = dent[e, 1]
                for t in range(nb):
                    if own[nz + e, t] == 0.0:
                        v[n + p + k, t] = dh[k] if half == 0 else dl[k]
            _point(pcode, ppar, pstart[i], pstop[i], nsym, v, nb)
            _rows(v, pout[i], res, half, nb)
        for t in range(nb):
            s = c[i, t]
            for e in range(zptr[i], zptr[i + 1]):
                if alpha[e, t] > 0:
                    j = zent[e, 1]
                    s = s + alpha[e, t] * (y[n + j, t] - y[j, t])
            out[i, t] = res[0, t] - s
            out[n + i, t] = res[1, t] + s


@njit(**HOT)
def _track(x, nb, rows, nt, n, hlo, hhi):
    for r in range(nt):
        j = rows[r]
        for t in range(nb):
            hlo[r, t] = _min(hlo[r, t], _min(x[j, t], x[n + j, t]))
            hhi[r, t] = _max(hhi[r, t], _max(x[j, t], x[n + j, t]))


@njit(**HOT)
def _dormand_prince(y0, k0, nb, h, steps, nt, u, m, w, dpa, dpb, y, hlo, hhi):
    """``steps`` Dormand-Prince 5 steps (``integrator.dormand_prince``) into ``y`` (2n, B),
    and the hull of the stage points in the first ``nt`` states of ``rows`` (0 or all)."""
    K, tmp, rows = w[W_K], w[W_TMP], m[M_JAC_IDX]
    n2 = y0.shape[0]
    n = n2 // 2
    dt = h / steps
    for i in range(n2):
        _rows(y0, i, y, i, nb)
    if nt:
        for r in range(nt):
            j = rows[r]
            for t in range(nb):
                hlo[r, t], hhi[r, t] = _min(y[j, t], y[n + j, t]), _max(y[j, t], y[n + j, t])
    for step in range(steps):
        if step:
            _field(y, nb, u, m, w, K[0], k0, True)
        else:
            for i in range(n2):
                _rows(k0, i, K[0], i, nb)
        for s in range(1, 7):
            coefs = dpb if s == 6 else dpa[s]
            c0 = dt * coefs[0]
            for i in range(n2):
                for t in range(nb):
                    tmp[i, t] = K[0, i, t] * c0
            for j in range(1, s):
                if coefs[j]:
                    cj = dt * coefs[j]
                    for i in range(n2):
                        for t in range(nb):
                            tmp[i, t] += K[j, i, t] * cj
            if s < 6:
                for i in range(n2):
                    for t in range(nb):
                        tmp[i, t] += y[i, t]
                _track(tmp, nb, rows, nt, n, hlo, hhi)
                _field(tmp, nb, u, m, w, K[s], k0, True)
            else:
                for i in range(n2):
                    for t in range(nb):
                        y[i, t] += tmp[i, t]
                _track(y, nb, rows, nt, n, hlo, hhi)


@njit(**HOT)
def _finish(t, d, ok, fine, delta, tol, hlo, hhi, rows, cfg, ylo, yhi, hl_out, hh_out, conv):
    """Padding of column t of a solve into column d of the outputs (``ReachSystem._solve``)."""
    n = tol.shape[0]
    atol, rr = cfg[C_ATOL], cfg[C_ROUND]
    ratio = -_INF
    for i in range(n):
        ratio = _max(ratio, delta[i, t] / tol[i, t])
    upper = -_INF
    for i in range(n):
        upper = _max(upper, delta[n + i, t] / tol[i, t])
    ratio = _max(ratio, upper)
    for i in range(n):
        pad = tol[i, t] * ratio
        ylo[i, d] = fine[i, t] - (pad + atol + rr * abs(fine[i, t]))
        yhi[i, d] = fine[n + i, t] + (pad + atol + rr * abs(fine[n + i, t]))
    for r in range(rows.shape[0]):
        j = rows[r]
        slack = _max(delta[j, t], delta[n + j, t]) + rr * (abs(hlo[r, t]) + abs(hhi[r, t]))
        hl_out[r, d] = hlo[r, t] - slack
        hh_out[r, d] = hhi[r, t] + slack
    conv[d] = ok


@njit(**HOT)
def _solve(y0, nb, u, h, m, w, cfg, dpa, dpb):
    """Step doubling (``integrator.integrate``) and padding of columns ``[0, nb)`` of y0
    (2n, B): bounds into w[W_YLO], w[W_YHI] (n, B), the hull into w[W_HL], w[W_HH] (r, B),
    the convergence into w[W_CONV] (B,). Compacts the context columns of the boxes it
    repeats."""
    ys, us, k0, coarse, fine, tol, hlo, hhi, pos = (
        w[W_YS], w[W_US], w[W_K0], w[W_COARSE], w[W_FINE], w[W_TOL], w[W_HLO], w[W_HHI], w[W_POS])
    own, alpha, c = w[W_OWN], w[W_ALPHA], w[W_C]
    rows = m[M_JAC_IDX]
    n2, p = y0.shape[0], u.shape[0]
    n = n2 // 2
    rtol, atol, max_steps = cfg[C_RTOL], cfg[C_ATOL], int(cfg[C_MAX_STEPS])
    for i in range(n2):
        _rows(y0, i, ys, i, nb)
    for j in range(p):
        _rows(u, j, us, j, nb)
    for t in range(nb):
        pos[t] = t
    cnt, mm = _I64(nb), _I64(cfg[C_STEPS])
    _field(ys, cnt, us, m, w, k0, k0, False)
    _dormand_prince(ys, k0, cnt, h, mm, _I64(0), us, m, w, dpa, dpb, coarse, hlo, hhi)
    while cnt:
        _dormand_prince(ys, k0, cnt, h, 2 * mm, rows.shape[0], us, m, w, dpa, dpb, fine, hlo, hhi)
        last = 4 * mm > max_steps
        keep = 0
        for t in range(cnt):
            ok = True
            for i in range(n2):
                coarse[i, t] = abs(fine[i, t] - coarse[i, t])  # now delta
            for i in range(n):
                tol[i, t] = abs(fine[n + i, t] - fine[i, t]) * rtol + atol
                ok &= coarse[i, t] <= tol[i, t] and coarse[n + i, t] <= tol[i, t]
            if ok or last:
                _finish(t, pos[t], ok, fine, coarse, tol, hlo, hhi, rows, cfg,
                        w[W_YLO], w[W_YHI], w[W_HL], w[W_HH], w[W_CONV])
                continue
            for i in range(n2):  # repeat with twice the steps: keep the column
                ys[i, keep], k0[i, keep], coarse[i, keep] = ys[i, t], k0[i, t], fine[i, t]
            for j in range(p):
                us[j, keep] = us[j, t]
            for e in range(own.shape[0]):
                own[e, keep], alpha[e, keep] = own[e, t], alpha[e, t]
            for i in range(n):
                c[i, keep] = c[i, t]
            pos[keep] = pos[t]
            keep += 1
        cnt = _I64(keep)
        mm *= 2


@njit(**HOT)
def _level(lo, hi, u, nb, parts, m, w, cfg, dpa, dpb, tlo, thi, fail, elo, ehi, jlo, jhi):
    """One step of length ``tau / parts`` (``ReachSystem._advance`` without its halving)
    for the boxes in rows ``[0, nb)`` of lo, hi (B, n), u (B, p).

    A box that succeeds gets its reach box in lo, hi, its tube in tlo, thi
    and ``fail`` 0; else ``fail`` is 1 (not finite), 2 (no enclosure) or 3
    (an enclosure in elo, ehi, but no valid or converged integration).
    """
    jac_rows, jac_idx, zl, zh = m[M_JAC_ROWS], m[M_JAC_IDX], m[M_ZL], m[M_ZH]
    y0, uc, act, bad, ylo, yhi, hl, hh, conv = (
        w[W_Y0], w[W_UC], w[W_ACT], w[W_BAD], w[W_YLO], w[W_YHI], w[W_HL], w[W_HH], w[W_CONV])
    n, p = lo.shape[1], u.shape[1]
    f = (m[M_FCODE], m[M_FPAR], m[M_FOUT], m[M_F_ROWS], m[M_DL], m[M_DH])
    fw = (w[W_FLO], w[W_FHI], w[W_CLO], w[W_CHI], w[W_NLO], w[W_NHI], w[W_FVLO], w[W_FVHI])
    jt = (m[M_JCODE], m[M_JPAR], m[M_JOUT], m[M_DENT], m[M_DPTR], m[M_JAC_ROWS], m[M_DL],
          m[M_DH])
    jw = (w[W_JVLO], w[W_JVHI], w[W_ALO], w[W_AHI])
    own, alpha, c = w[W_OWN], w[W_ALPHA], w[W_C]
    iters, inflate = int(cfg[C_PICARD_ITERS]), cfg[C_PICARD_INFLATE]
    h = cfg[C_TAU] / parts
    na = 0
    for t in range(nb):
        fail[t] = 0
        finite = True
        for i in range(n):
            finite &= np.isfinite(lo[t, i]) and np.isfinite(hi[t, i])
        if not finite:
            fail[t] = 1
            continue
        if not _enclose(lo[t], hi[t], u[t], h, f, fw, iters, inflate, elo[t], ehi[t]):
            fail[t] = 2
            continue
        for i in range(n):  # ReachSystem._region
            g = cfg[C_JAC_REL] * (ehi[t, i] - elo[t, i])
            g += cfg[C_JAC_ABS] * (1.0 + abs(elo[t, i]) + abs(ehi[t, i]))
            jlo[t, i], jhi[t, i] = elo[t, i] - g, ehi[t, i] + g
            if cfg[C_GLOBAL]:
                jlo[t, i], jhi[t, i] = _min(jlo[t, i], zl[i]), _max(jhi[t, i], zh[i])
            if not jac_rows[i]:
                jlo[t, i], jhi[t, i] = -_INF, _INF
        act[na] = t
        na += 1
    for _ in range(int(cfg[C_ROUNDS])):
        if na == 0:
            break
        for a in range(na):
            t = act[a]
            for i in range(n):
                y0[i, a], y0[n + i, a] = lo[t, i], hi[t, i]
            for j in range(p):
                uc[j, a] = u[t, j]
            bad[a] = _context(jlo[t], jhi[t], u[t], jt, jw, own, alpha, c, a)
        _solve(y0, _I64(na), uc, h, m, w, cfg, dpa, dpb)
        keep = 0
        for a in range(na):
            t = act[a]
            inside, finite = True, True
            for r in range(jac_idx.shape[0]):
                j = jac_idx[r]
                inside &= hl[r, a] >= jlo[t, j] and hh[r, a] <= jhi[t, j]
            for i in range(n):
                finite &= np.isfinite(ylo[i, a]) and np.isfinite(yhi[i, a])
            if not (conv[a] and not bad[a] and finite):
                fail[t] = 3
                continue
            if inside:
                for i in range(n):
                    lo[t, i], hi[t, i] = ylo[i, a], yhi[i, a]
                    tlo[t, i], thi[t, i] = _min(tlo[t, i], elo[t, i]), _max(thi[t, i], ehi[t, i])
                continue
            for r in range(jac_idx.shape[0]):  # widen the region, try again
                j = jac_idx[r]
                g = cfg[C_MARGIN] * (hh[r, a] - hl[r, a])
                g += 1e-9 * (1.0 + abs(hl[r, a]) + abs(hh[r, a]))
                if hl[r, a] < jlo[t, j]:
                    jlo[t, j] = hl[r, a] - g
                if hh[r, a] > jhi[t, j]:
                    jhi[t, j] = hh[r, a] + g
            act[keep] = t
            keep += 1
        na = keep
    for a in range(na):
        fail[act[a]] = 3


@njit(**OPTS)
def _fallback(t, code, parts, lo, hi, u, m, w, cfg, dpa, dpb, tlo, thi, elo, ehi, one):
    """Box t failed a step of ``tau / parts`` with ``code`` 2 or 3: the halvings of
    ``ReachSystem._advance``, depth first. Returns 1 if ``f`` has no finite bound on a
    box (the numpy reference raises the DomainError), else 0."""
    sfail, selo, sehi, sjlo, sjhi, parts_of, depth_of, blo, bhi, bu, btlo, bthi = one
    n = lo.shape[1]
    _rows(u, t, bu, 0, u.shape[1])
    _rows(elo, t, selo, 0, n)
    _rows(ehi, t, sehi, 0, n)
    top, depth = 0, 0
    while True:
        if code > 1:  # ReachSystem._singular, then halve or give up
            _bounds(m[M_FCODE], m[M_FPAR], m[M_FOUT], lo[t], hi[t], u[t], m[M_DL], m[M_DH],
                    w[W_FVLO], w[W_FVHI], w[W_FLO], w[W_FHI])
            for i in range(n):
                if not (np.isfinite(w[W_FLO][i]) and np.isfinite(w[W_FHI][i])):
                    return 1
            jt = (m[M_JCODE], m[M_JPAR], m[M_JOUT], m[M_DENT], m[M_DPTR], m[M_JAC_ROWS], m[M_DL],
                  m[M_DH])
            jw = (w[W_JVLO], w[W_JVHI], w[W_ALO], w[W_AHI])
            hopeless = _context(lo[t], hi[t], u[t], jt, jw, w[W_OWN], w[W_ALPHA], w[W_C], 0)
            if not hopeless and depth < int(cfg[C_SPLITS]):
                for _k in range(2):
                    parts_of[top], depth_of[top] = 2 * parts, depth + 1
                    top += 1
                code = 0
        if code:  # no answer: [-inf, inf], the tube of an enclosure if there was one
            for i in range(n):
                lo[t, i], hi[t, i] = -_INF, _INF
                if code == 3:
                    tlo[t, i], thi[t, i] = _min(tlo[t, i], selo[0, i]), _max(thi[t, i], sehi[0, i])
                else:
                    tlo[t, i], thi[t, i] = -_INF, _INF
        if top == 0:
            return 0
        top -= 1
        parts, depth = parts_of[top], depth_of[top]
        for src, dst in ((lo, blo), (hi, bhi), (tlo, btlo), (thi, bthi)):
            _rows(src, t, dst, 0, n)
        _level(blo, bhi, bu, _I64(1), parts, m, w, cfg, dpa, dpb, btlo, bthi, sfail, selo, sehi,
               sjlo, sjhi)
        for src, dst in ((blo, lo), (bhi, hi), (btlo, tlo), (bthi, thi)):
            _rows(src, 0, dst, t, n)
        code = sfail[0]


@njit(**OPTS)
def _workspace(n, p, q, m, B):
    """Scratch arrays of one call (the indices used above)."""
    nsym, E, r = n + p + q, m[M_JOUT].shape[0], m[M_JAC_IDX].shape[0]
    kf, kj = nsym + m[M_FCODE].shape[0], nsym + m[M_JCODE].shape[0]
    kp = nsym + m[M_PCODE].shape[0]
    return (
        np.empty(kf), np.empty(kf),  # 0, 1: F tape
        np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n),  # 2-7
        np.empty((E, B)), np.empty((E, B)),  # 8, 9: own, alpha
        np.empty(kj), np.empty(kj), np.empty(n), np.empty(n),  # 10-13: Jacobian tape
        np.empty((n, B)), np.empty((kp, B)), np.empty((2, B)),  # 14-16: c, point tape
        np.empty((6, 2 * n, B)), np.empty((2 * n, B)),  # 17, 18: stages, their sum
        np.empty((2 * n, B)), np.empty((p, B)), np.empty((2 * n, B)),  # 19-21: solve
        np.empty((2 * n, B)), np.empty((2 * n, B)), np.empty((n, B)),  # 22-24
        np.empty((r, B)), np.empty((r, B)), np.empty(B, dtype=np.int64),  # 25-27
        np.empty((2 * n, B)), np.empty((p, B)), np.empty(B, dtype=np.int64),  # 28-30: level
        np.empty(B, dtype=np.bool_), np.empty((n, B)), np.empty((n, B)),  # 31-33
        np.empty((r, B)), np.empty((r, B)), np.empty(B, dtype=np.bool_),  # 34-36
    )


@njit(**OPTS)
def reach_rows(lower, upper, inputs, start, stop, out, status, m, cfg, dpa, dpb):
    """Reach boxes and tubes of rows ``[start, stop)`` of a batch, without the GIL.

    Parameters
    ----------
    lower, upper : ndarray, shape (N, n)
    inputs : ndarray, shape (N, p)
    out : ndarray, shape (4, N, n)
        Written: reach box lower and upper bounds, tube lower and upper bounds.
    status : ndarray of int8, shape (N,)
        Written: 0 done, 1 for the numpy reference.
    m : tuple of arrays
        The model (see the comment above :func:`_args`).
    cfg : ndarray, shape (15,)
        The configuration and constants (``C_*``).
    dpa, dpb : ndarray, shape (6, 5) and (6,)
        The Dormand-Prince 5 coefficients.
    """
    n, p, q = lower.shape[1], inputs.shape[1], m[M_DL].shape[0]
    B = min(BLOCK, max(stop - start, 1))
    w = _workspace(n, p, q, m, B)
    lo, hi, tlo, thi = np.empty((B, n)), np.empty((B, n)), np.empty((B, n)), np.empty((B, n))
    elo, ehi, jlo, jhi = np.empty((B, n)), np.empty((B, n)), np.empty((B, n)), np.empty((B, n))
    u = np.empty((B, p))
    fail, st = np.empty(B, dtype=np.int64), np.empty(B, dtype=np.int8)
    depth = int(cfg[C_SPLITS]) + 2
    one = (np.empty(1, dtype=np.int64), np.empty((1, n)), np.empty((1, n)), np.empty((1, n)),
           np.empty((1, n)), np.empty(depth, dtype=np.int64), np.empty(depth, dtype=np.int64),
           np.empty((1, n)), np.empty((1, n)), np.empty((1, p)), np.empty((1, n)), np.empty((1, n)))
    substeps = int(cfg[C_SUBSTEPS])
    for b0 in range(start, stop, B):
        nb = min(B, stop - b0)
        for t in range(nb):  # (element by element: slice assignments compile slowly)
            _rows(lower, b0 + t, lo, t, n)
            _rows(upper, b0 + t, hi, t, n)
            _rows(inputs, b0 + t, u, t, p)
            _rows(lo, t, tlo, t, n)
            _rows(hi, t, thi, t, n)
            st[t] = 0
        for _ in range(substeps):
            _level(lo, hi, u, nb, substeps, m, w, cfg, dpa, dpb, tlo, thi, fail, elo, ehi, jlo, jhi)
            for t in range(nb):
                if fail[t] == 1:
                    for i in range(n):
                        lo[t, i], hi[t, i], tlo[t, i], thi[t, i] = -_INF, _INF, -_INF, _INF
                elif fail[t] and not st[t]:
                    st[t] = _fallback(t, fail[t], substeps, lo, hi, u, m, w, cfg, dpa, dpb,
                                      tlo, thi, elo, ehi, one)
        for t in range(nb):
            for i in range(n):
                out[0, b0 + t, i], out[1, b0 + t, i] = lo[t, i], hi[t, i]
                out[2, b0 + t, i], out[3, b0 + t, i] = tlo[t, i], thi[t, i]
            status[b0 + t] = st[t]
