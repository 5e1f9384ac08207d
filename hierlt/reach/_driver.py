"""Template of the compiled reach kernel: Theorem 1 for one box at a time.

Not imported as such: :mod:`hierlt.reach.kernel` reads this text, appends the
code it generates from the model (the sizes and index tables below, and the
functions ``f_interval``, ``j_interval`` and ``field``, which replace the
placeholders) and loads the result with :func:`hierlt.dynamics.codegen.load_module`.
The steps, their order and their constants are those of
:mod:`hierlt.reach.reference`, one box at a time instead of vectorized.
"""

import math

import numpy as np
from numba import njit, prange

from hierlt.reach import _interval_nb as iv  # noqa: F401 (used by the generated code)

OPTS = {"cache": True, "error_model": "numpy"}
EPS = 2.220446049250313e-16
PICARD_ITERS = 8
PICARD_INFLATE = 0.05
JAC_INFLATE_REL, JAC_INFLATE_ABS = 1e-9, 1e-12
VALIDITY_ROUNDS = 4
VALIDITY_MARGIN = 0.1
ROUND_REL = 64 * EPS
CHUNK = 64  # boxes per parallel task (one workspace each)
DP_A = np.array([
    [0.0, 0.0, 0.0, 0.0, 0.0],
    [1 / 5, 0.0, 0.0, 0.0, 0.0],
    [3 / 40, 9 / 40, 0.0, 0.0, 0.0],
    [44 / 45, -56 / 15, 32 / 9, 0.0, 0.0],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0.0],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
])
DP_B = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84])

# Rows of the per-task workspace W (width >= 2n, the used Jacobian entries, p): no array views
# are made in the hot loops.
BLO, BHI, TLO, THI, CLO, CHI, NLO, NHI, FLO, FHI, ELO, EHI, JLO, JHI, JLE, JHE = range(16)
JA, JB, OWN, ALPHA, DSL, DSH, CC, Y0, K0, COARSE, FINE, DELTA, TMP = range(16, 29)
K1 = 29  # the six stages of a step: rows K1 + s, s = 0..5
HLO, HHI, YLO, YHI, U = range(35, 40)
ROWS = 40

# ------------------------------------------------- generated (placeholders)
N = 1  # states
P = 0  # inputs
NZ = 0  # off-diagonal z-entries of the Jacobian that are not structurally zero
ND = 0  # d-entries
DENT_I = np.zeros(0, dtype=np.int64)  # row of each d-entry
DENT_K = np.zeros(0, dtype=np.int64)  # disturbance of each d-entry
JAC_ROWS = np.zeros(1, dtype=np.bool_)  # states the used Jacobian entries depend on
JAC_IDX = np.zeros(0, dtype=np.int64)
F_ROWS = np.zeros(1, dtype=np.bool_)  # states f depends on


@njit(**OPTS)
def f_interval(W, rlo, rhi, dl, dh):  # pragma: no cover - replaced
    """Interval extension of f over the box in rows rlo, rhi, the input and D into rows FLO, FHI."""


@njit(**OPTS)
def j_interval(W, rlo, rhi, dl, dh):  # pragma: no cover - replaced
    """Bounds of the used Jacobian entries (z-entries then d-entries) into rows JA, JB."""


@njit(**OPTS)
def field(W, ry, rout, dl, dh):  # pragma: no cover - replaced
    """Duplicated vector field h: row ry (2n) -> row rout (2n)."""


# ------------------------------------------------------------ static part
@njit(**OPTS)
def image(W, h, rlo, rhi):
    """``X0 + [0, h] [F]`` (X0 in rows BLO, BHI, F in FLO, FHI) into rows rlo, rhi, outward rounded."""
    for i in range(N):
        a = iv.down(iv.mn(W[FLO, i], 0.0) * h)
        W[rlo, i] = iv.down(a + W[BLO, i])
        b = iv.up(iv.mx(W[FHI, i], 0.0) * h)
        W[rhi, i] = iv.up(b + W[BHI, i])


@njit(**OPTS)
def enclose(W, dl, dh, h):
    """Interval Picard iteration from the box; the enclosure goes to rows ELO, EHI. Returns success."""
    f_interval(W, BLO, BHI, dl, dh)
    image(W, h, CLO, CHI)
    for i in range(N):
        tiny = 1e-12 * (1.0 + abs(W[CLO, i]) + abs(W[CHI, i]))
        W[CLO, i] -= tiny
        W[CHI, i] += tiny
    changed = True
    for it in range(PICARD_ITERS):
        if changed:
            f_interval(W, CLO, CHI, dl, dh)
        image(W, h, NLO, NHI)
        inside = True
        finite = True
        for i in range(N):
            inside = inside and W[NLO, i] > W[CLO, i] and W[NHI, i] < W[CHI, i]
            finite = finite and np.isfinite(W[NLO, i]) and np.isfinite(W[NHI, i])
        if inside:
            for i in range(N):
                W[ELO, i], W[EHI, i] = W[NLO, i], W[NHI, i]
            return True
        if not finite:
            return False
        changed = False
        c = PICARD_INFLATE * (1 + it)
        for i in range(N):
            clo, chi, nlo, nhi = W[CLO, i], W[CHI, i], W[NLO, i], W[NHI, i]
            if not (nlo > clo and nhi < chi):
                eps = c * (iv.mx(chi, nhi) - iv.mn(clo, nlo))
                eps += 1e-12 * (1.0 + abs(nlo) + abs(nhi))
                W[CLO, i] = iv.mn(clo, nlo) - eps
                W[CHI, i] = iv.mx(chi, nhi) + eps
                changed = changed or F_ROWS[i]
    return False


@njit(**OPTS)
def region(W, glob, zl, zh):
    """Where the Jacobian bounds are taken (rows JLO, JHI): the enclosure slightly inflated."""
    for i in range(N):
        elo, ehi = W[ELO, i], W[EHI, i]
        wd = JAC_INFLATE_REL * (ehi - elo) + JAC_INFLATE_ABS * (1.0 + abs(elo) + abs(ehi))
        jlo, jhi = elo - wd, ehi + wd
        if glob:
            jlo, jhi = iv.mn(jlo, zl[i]), iv.mx(jhi, zh[i])
        if not JAC_ROWS[i]:
            jlo, jhi = -np.inf, np.inf
        W[JLO, i], W[JHI, i] = jlo, jhi


@njit(**OPTS)
def context(W, rlo, rhi, dl, dh):
    """Cases C1-C4 from the Jacobian bounds over the region in rows rlo, rhi.

    Fills rows OWN, ALPHA (z-entries), DSL, DSH (d-entries) and CC; returns True if a bound is
    not finite."""
    for i in range(N):
        W[JLE, i] = W[rlo, i] if JAC_ROWS[i] else 0.0
        W[JHE, i] = W[rhi, i] if JAC_ROWS[i] else 0.0
        W[CC, i] = 0.0
    j_interval(W, JLE, JHE, dl, dh)
    bad = False
    for e in range(NZ + ND):
        a, b = W[JA, e], W[JB, e]
        bad = bad or not (np.isfinite(a) and np.isfinite(b))
        o = a + b >= 0
        al = iv.mx(-a, 0.0) if o else iv.mx(b, 0.0)
        if e < NZ:
            W[OWN, e] = 1.0 if o else 0.0
            W[ALPHA, e] = al
        else:
            k = DENT_K[e - NZ]
            W[DSL, e - NZ] = dl[k] if o else dh[k]
            W[DSH, e - NZ] = dh[k] if o else dl[k]
            if al > 0:
                i = DENT_I[e - NZ]
                W[CC, i] = W[CC, i] + al * (dh[k] - dl[k])
    return bad


@njit(**OPTS)
def track(W, r):
    for q in range(JAC_IDX.shape[0]):
        j = JAC_IDX[q]
        W[HLO, q] = iv.mn(W[HLO, q], iv.mn(W[r, j], W[r, N + j]))
        W[HHI, q] = iv.mx(W[HHI, q], iv.mx(W[r, j], W[r, N + j]))


@njit(**OPTS)
def rk(W, h, m, hull, ry, dl, dh):
    """``m`` Dormand-Prince 5 steps of size ``h/m`` from row Y0 (its field in row K0) into row
    ry; with ``hull``, the hull of both halves over the stage points into rows HLO, HHI."""
    dt = h / m
    for i in range(2 * N):
        W[ry, i] = W[Y0, i]
    if hull:
        for q in range(JAC_IDX.shape[0]):
            j = JAC_IDX[q]
            W[HLO, q] = iv.mn(W[ry, j], W[ry, N + j])
            W[HHI, q] = iv.mx(W[ry, j], W[ry, N + j])
    for step in range(m):
        if step:
            field(W, ry, K1, dl, dh)
        else:
            for i in range(2 * N):
                W[K1, i] = W[K0, i]
        for s in range(1, 6):
            for i in range(2 * N):
                acc = W[K1, i] * (dt * DP_A[s, 0])
                for r in range(1, s):
                    acc += W[K1 + r, i] * (dt * DP_A[s, r])
                W[TMP, i] = acc + W[ry, i]
            if hull:
                track(W, TMP)
            field(W, TMP, K1 + s, dl, dh)
        for i in range(2 * N):
            acc = W[K1, i] * (dt * DP_B[0])
            for r in range(2, 6):
                acc += W[K1 + r, i] * (dt * DP_B[r])
            W[ry, i] = W[ry, i] + acc
        if hull:
            track(W, ry)


@njit(**OPTS)
def integrate(W, h, steps, rtol, atol, max_steps, dl, dh):
    """Step doubling from row Y0: the finer solution into FINE, ``|fine - coarse|`` into DELTA,
    the stage hull of the finer one into HLO, HHI. Returns whether the tolerance is met."""
    field(W, Y0, K0, dl, dh)
    m = steps
    rk(W, h, m, False, COARSE, dl, dh)
    while True:
        rk(W, h, 2 * m, True, FINE, dl, dh)
        ok = True
        for i in range(N):
            wd = abs(W[FINE, N + i] - W[FINE, i]) * rtol + atol
            W[DELTA, i] = abs(W[FINE, i] - W[COARSE, i])
            W[DELTA, N + i] = abs(W[FINE, N + i] - W[COARSE, N + i])
            ok = ok and W[DELTA, i] <= wd and W[DELTA, N + i] <= wd
        if ok or 4 * m > max_steps:
            return ok
        for i in range(2 * N):
            W[COARSE, i] = W[FINE, i]
        m *= 2


@njit(**OPTS)
def attempt(W, h, cfg, dl, dh, zl, zh):
    """One step of length h from the box in rows BLO, BHI. Returns 0 (the box replaced by the
    result), 1 (failed; enclosure in ELO, EHI), 2 (no enclosure) or 3 (box not finite)."""
    steps, rtol, atol, max_steps, glob = int(cfg[0]), cfg[1], cfg[2], int(cfg[3]), cfg[4] != 0
    for i in range(N):
        if not (np.isfinite(W[BLO, i]) and np.isfinite(W[BHI, i])):
            return 3
    if not enclose(W, dl, dh, h):
        return 2
    region(W, glob, zl, zh)
    for i in range(N):
        W[Y0, i], W[Y0, N + i] = W[BLO, i], W[BHI, i]
    for _ in range(VALIDITY_ROUNDS):
        bad = context(W, JLO, JHI, dl, dh)
        conv = integrate(W, h, steps, rtol, atol, max_steps, dl, dh)
        sound = conv and not bad
        for i in range(N):
            ylo = W[FINE, i] - (W[DELTA, i] + atol + ROUND_REL * abs(W[FINE, i]))
            yhi = W[FINE, N + i] + (W[DELTA, N + i] + atol + ROUND_REL * abs(W[FINE, N + i]))
            sound = sound and np.isfinite(ylo) and np.isfinite(yhi)
            W[YLO, i], W[YHI, i] = ylo, yhi
        if not sound:
            return 1
        inside = True
        for q in range(JAC_IDX.shape[0]):
            j = JAC_IDX[q]
            slack = iv.mx(W[DELTA, j], W[DELTA, N + j]) + ROUND_REL * (abs(W[HLO, q]) + abs(W[HHI, q]))
            W[HLO, q] -= slack
            W[HHI, q] += slack
            inside = inside and W[HLO, q] >= W[JLO, j] and W[HHI, q] <= W[JHI, j]
        if inside:
            for i in range(N):
                W[BLO, i], W[BHI, i] = W[YLO, i], W[YHI, i]
            return 0
        for q in range(JAC_IDX.shape[0]):
            j = JAC_IDX[q]
            hlo, hhi = W[HLO, q], W[HHI, q]
            margin = VALIDITY_MARGIN * (hhi - hlo)
            margin += 1e-9 * (1.0 + abs(hlo) + abs(hhi))
            if hlo < W[JLO, j]:
                W[JLO, j] = hlo - margin
            if hhi > W[JHI, j]:
                W[JHI, j] = hhi + margin
    return 1


@njit(**OPTS)
def singular(W, dl, dh):
    """-1 if the Jacobian bounds are not finite on the box, 2 + i if f_i is not, else 0."""
    f_interval(W, BLO, BHI, dl, dh)
    for i in range(N):
        if not (np.isfinite(W[FLO, i]) and np.isfinite(W[FHI, i])):
            return 2 + i
    return -1 if context(W, BLO, BHI, dl, dh) else 0


@njit(**OPTS)
def tube_hull(W, lo, hi):
    for i in range(N):
        W[TLO, i] = iv.mn(W[TLO, i], W[lo, i])
        W[THI, i] = iv.mx(W[THI, i], W[hi, i])


@njit(**OPTS)
def advance(W, h, cfg, dl, dh, zl, zh, pending):
    """One (sub)step of length h from rows BLO, BHI, halved where needed (depth first, in the
    order of the reference's recursion). Replaces the box by the result and widens the tube
    (rows TLO, THI); returns 0 or a domain status 2 + i."""
    max_splits = int(cfg[5])
    pending[:] = 0
    pending[0] = 1
    d = 0
    while d >= 0:
        if pending[d] == 0:
            d -= 1
            continue
        pending[d] -= 1
        r = attempt(W, math.ldexp(h, -d), cfg, dl, dh, zl, zh)
        if r == 0:
            tube_hull(W, ELO, EHI)
            continue
        if r != 3:
            s = singular(W, dl, dh)
            if s >= 2:
                return s
            if d < max_splits and s == 0:
                pending[d + 1] += 2
                d += 1
                continue
        if r == 1:
            tube_hull(W, ELO, EHI)
        else:
            for i in range(N):
                W[TLO, i], W[THI, i] = -np.inf, np.inf
        for i in range(N):
            W[BLO, i], W[BHI, i] = -np.inf, np.inf
    return 0


@njit(**OPTS)
def reach_range(lo, hi, u, dl, dh, zl, zh, h, substeps, cfg, out, status, start, stop):
    """Boxes start..stop-1 of the batch, with one workspace."""
    W = np.zeros((ROWS, max(2 * N, NZ + ND, P, 1)))
    pending = np.zeros(int(cfg[5]) + 2, dtype=np.int64)
    for b in range(start, stop):
        for i in range(N):
            W[BLO, i], W[BHI, i] = lo[b, i], hi[b, i]
            W[TLO, i], W[THI, i] = lo[b, i], hi[b, i]
        for k in range(P):
            W[U, k] = u[b, k]
        for _ in range(substeps):
            s = advance(W, h, cfg, dl, dh, zl, zh, pending)
            if s:
                status[b] = s
                break
        for i in range(N):
            out[0, b, i], out[1, b, i] = W[BLO, i], W[BHI, i]
            out[2, b, i], out[3, b, i] = W[TLO, i], W[THI, i]


@njit(parallel=True, **OPTS)
def reach_batch(lo, hi, u, dl, dh, zl, zh, tau, substeps, cfg, out):
    """Reach boxes out[0], out[1] and tubes out[2], out[3] (N, n) of N boxes; returns a status (N,):
    0, or 2 + i where f_i has no finite bound (the box it failed on is then in out[0], out[1])."""
    nb = lo.shape[0]
    status = np.zeros(nb, dtype=np.int64)
    h = tau / substeps
    for chunk in prange((nb + CHUNK - 1) // CHUNK):
        reach_range(lo, hi, u, dl, dh, zl, zh, h, substeps, cfg, out, status, chunk * CHUNK,
                    min(nb, (chunk + 1) * CHUNK))
    return status
