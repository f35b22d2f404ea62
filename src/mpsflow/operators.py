"""Particle-interaction operators (equations.md sections 3-6).

Every operator takes the positions, the particle kinds and a CSR neighbour
list ``(indptr, indices)`` whose pairs include at least all pairs within the
operator's radius; the operator recomputes distances and applies its own
radius. Rows of dummy particles are skipped (set to zero): dummies only take
part in sums as neighbours, and only where the spec says so.

Sign conventions follow equations.md section 1: for SPH expressions
``r_ij = r_i - r_j`` and ``grad_i W_ij = W'(r_ij) r_ij / r_ij``.

Invariants: a parallel loop writes only its own rows and sums each row in the row's
(sorted) neighbour order, so every result is bit-identical for any thread count; the
SPH Laplacian's pair weight depends on r_ij alone (symmetric in i and j, which keeps
the PPE matrix symmetric), and so does the HL kernel's; the MPS and CMPS gradients of
a constant field are exactly 0 (p_hat = min); the CMPS pair terms are antisymmetric
(momentum); the corrective-matrix gradient of p_j - p_i is exact for linear fields
wherever the matrix is applied (docs/operators.md); the collision model does not
depend on the particle order.

**Staged rows.** The divergence and the MPS gradient, whose pair terms gather many
neighbour values and need a square root and a division, work row by row in two
loops: the first gathers the neighbours' values (positions, velocities, pressures)
into short per-thread buffers, with no square root or division; the second
evaluates the kernel on those contiguous buffers and sums. Where gathered loads are
emulated (no fast gather instruction), LLVM keeps a loop that both gathers that much
and divides scalar; the contiguous loop runs the square roots and divisions in SIMD
lanes. The staging loops combine their tests with ``&`` and ``|`` (no jumps). The SPH
density and the PND, with fewer gathers, run in SIMD lanes as one loop. Timings:
``docs/performance.md``, appendix, "operators.py".
"""

from __future__ import annotations

import itertools

import numpy as np
from numba import njit, prange

from .compiled import FASTMATH, PARALLEL
from .kernels import mps_weight, quadratic_dw_over_r, quadratic_w
from .particles import DUMMY, FLUID
from .rows import pair_difference, squared_distance

#: Divergence formula codes used by :func:`divergence` (equations.md section 6).
BDAF: int = 0
DDAF: int = 1
SDAF: int = 2
DIVERGENCE_FORMULAS: dict[str, int] = {"bdaf": BDAF, "ddaf": DDAF, "sdaf": SDAF}

#: Pressure-gradient forms: :func:`sph_gradient` takes GRADIENT_DIFFERENCE (the SPH
#: difference gradient) or GRADIENT_SYMMETRIC; :func:`mps_gradient` takes
#: GRADIENT_DIFFERENCE (p_j - p_i), GRADIENT_MPS or GRADIENT_CMPS as its pair numerator.
GRADIENT_DIFFERENCE: int = 0
GRADIENT_SYMMETRIC: int = 1
GRADIENT_MPS: int = 2
GRADIENT_CMPS: int = 3


@njit(cache=True)
def max_row_length(indptr):
    """The largest number of pairs in one row of a CSR neighbour list (the size of the
    staged rows' buffers)."""
    longest = 0
    for i in range(indptr.shape[0] - 1):
        longest = max(longest, np.int64(indptr[i + 1] - indptr[i]))
    return longest


def lattice_constants(l0: float, re: float, dim: int) -> tuple[float, float]:
    """Return (n0, lambda) of an interior particle of the ideal square/cubic lattice (section 3).

    n0 = sum_j w(|r_j - r_i|) and lambda = sum_j |r_j - r_i|^2 w_ij / sum_j w_ij,
    both over all lattice neighbours j != i within r_e.
    """
    if l0 <= 0.0 or re <= 0.0:
        raise ValueError("spacing and effective radius must be positive")
    m = int(np.ceil(re / l0)) + 1
    n0 = 0.0
    moment = 0.0
    for offset in itertools.product(range(-m, m + 1), repeat=dim):
        r = l0 * float(np.sqrt(sum(o * o for o in offset)))
        if 0.0 < r < re:
            w = re / r - 1.0
            n0 += w
            moment += r * r * w
    return n0, moment / n0


@njit(cache=True, parallel=PARALLEL, fastmath=FASTMATH)
def pnd(position, kind, indptr, indices, re):
    """Particle number density n_i = sum_{j != i} w(r_ij) (section 3); all kinds count as j."""
    n = position.shape[0]
    out = np.zeros(n)
    for i in prange(n):
        if kind[i] == DUMMY:
            continue
        s = 0.0
        for p in range(indptr[i], indptr[i + 1]):
            s += mps_weight(squared_distance(position, i, indices[p]), re)
        out[i] = s
    return out


@njit(cache=True, parallel=PARALLEL, fastmath=FASTMATH)
def sph_density(position, kind, indptr, indices, h, alpha, mass, count_dummies):
    """SPH summation density rho_i = sum_j m W_ij incl. the self term (section 4); 0 on
    dummy rows.

    Neighbours j are fluid and wall particles (dummies excluded, section 15), and every
    kind with ``count_dummies`` (the concentration C_i = V0 sum_j W_ij of the shifting,
    ``mass`` = V0: docs/surface-and-shifting.md). Invariant: the same value at every
    interior particle of the ideal lattice.
    """
    n = position.shape[0]
    out = np.zeros(n)
    w0 = quadratic_w(0.0, h, alpha)
    for i in prange(n):
        if kind[i] == DUMMY:
            continue
        s = w0
        for p in range(indptr[i], indptr[i + 1]):
            j = indices[p]
            w = quadratic_w(np.sqrt(squared_distance(position, i, j)), h, alpha)
            s += 0.0 if kind[j] == DUMMY and not count_dummies else w  # a select: SIMD
        out[i] = mass * s
    return out


@njit(cache=True, parallel=PARALLEL, fastmath=FASTMATH)
def divergence(position, velocity, kind, density, indptr, indices, h, alpha, mass, formula):
    """Velocity divergence D_i by BDAF, DDAF or SDAF (section 6, the paper's eqs. 28, 32, 36).

    * BDAF: D_i = sum_j (m/rho_j) u_j . grad_i W_ij
    * DDAF: D_i = (1/rho_i) sum_j m (u_j - u_i) . grad_i W_ij
    * SDAF: D_i = rho_i sum_j m (u_i/rho_i^2 + u_j/rho_j^2) . grad_i W_ij

    Neighbours j are fluid and wall particles (walls carry u = 0); dummy rows are 0.
    With grad_i W_ij = (W'/r) r_ij each pair term is (W'/r) (c_j u_j + c_i u_i) . r_ij
    with r_ij = r_i - r_j and the formula's weights: BDAF c_j = 1/rho_j, c_i = 0;
    DDAF c_j = 1, c_i = -1 (so the term is exactly (u_j - u_i) . r_ij); SDAF
    c_j = 1/rho_j^2, c_i = 1/rho_i^2, computed once per particle. Staged rows (see the
    module's docstring): the first loop stages r_ij^2 and the dot product, 0 for a
    dummy neighbour; the second multiplies by W'/r.
    """
    n, d = position.shape
    out = np.zeros(n)
    bdaf, ddaf = formula == BDAF, formula == DDAF
    weight = np.empty(n)  # c_j of every particle
    for i in prange(n):
        rho = density[i]
        weight[i] = 1.0 / rho if bdaf else (1.0 if ddaf else 1.0 / (rho * rho))
    longest = max_row_length(indptr)
    for i in prange(n):
        if kind[i] == DUMMY:
            continue
        r2 = np.empty(longest)
        dot = np.empty(longest)
        c_i = 0.0 if bdaf else (-1.0 if ddaf else weight[i])
        lo = indptr[i]
        m = indptr[i + 1] - lo
        for k in range(m):
            j = indices[lo + k]
            c_j = weight[j]
            dx, dy, dz = pair_difference(position, j, i)  # r_ij = r_i - r_j
            t = (c_j * velocity[j, 0] + c_i * velocity[i, 0]) * dx
            if d > 1:  # tests that do not change in the loop (see pair_difference)
                t += (c_j * velocity[j, 1] + c_i * velocity[i, 1]) * dy
            if d > 2:
                t += (c_j * velocity[j, 2] + c_i * velocity[i, 2]) * dz
            r2[k] = dx * dx + dy * dy + dz * dz
            dot[k] = 0.0 if kind[j] == DUMMY else t
        s = 0.0
        for k in range(m):
            s += quadratic_dw_over_r(np.sqrt(r2[k]), h, alpha) * dot[k]
        s *= mass
        rho_i = density[i]
        if formula == BDAF:
            out[i] = s
        elif formula == DDAF:
            out[i] = s / rho_i
        else:
            out[i] = rho_i * s
    return out


@njit(cache=True, inline="always")
def sph_laplacian_factor(r, h, dw_scale, eta):
    """-2 r W'(r) / (r^2 + eta^2) times a constant, by the formula alone (section 5).

    W'(r) = (alpha_d / h)(3/8 q - 3/4) (:func:`mpsflow.kernels.quadratic_dw`);
    ``dw_scale`` is its factor alpha_d / h times whatever constant the caller wants
    in the result (the PPE passes V alpha_d / h), computed once outside the pair loop.
    On 0 < r < 2h this is the SPH Laplacian's pair weight -2 F_ij > 0; at r >= 2h it
    is <= 0 and at r = 0 it is -0 (NaN if eta = 0, a division by zero outside numba's
    parallel kernels), so a caller keeps only positive values (the PPE assembly) or
    selects it by r. With no test of its own, the pair
    loops that call it run in SIMD lanes (tests on r inside kept them scalar).
    """
    return -2.0 * dw_scale * r * (0.375 * r / h - 0.75) / (r * r + eta * eta)


@njit(cache=True, inline="always")
def hl_weight(r2, re):
    """r_e / r^3 for 0 < r < r_e, else 0, of r2 = r^2: the pair kernel of the higher-order
    Laplacian (Khayyer & Gotoh 2010; docs/operators.md), |d^2 w / dr^2| / 2 of the MPS
    weight w = r_e / r - 1. Like :func:`mpsflow.kernels.mps_weight`, a computed value
    then a select (no branch); NaN propagates."""
    r = np.sqrt(re * re if r2 <= 0.0 else r2)
    k = re / (r * r2)
    return 0.0 if (r2 <= 0.0 or r2 >= re * re) else k


def lattice_inverse_distance(l0: float, re: float, dim: int) -> float:
    """sum_j 1 / |r_j - r_i| over the neighbours j != i within r_e of an interior
    particle of the ideal square/cubic lattice (1/m): the lattice moment
    sum_j |r_ij|^2 (r_e / r_ij^3) / r_e of the HL kernel, which normalises it."""
    if l0 <= 0.0 or re <= 0.0:
        raise ValueError("spacing and effective radius must be positive")
    m = int(np.ceil(re / l0)) + 1
    total = 0.0
    for offset in itertools.product(range(-m, m + 1), repeat=dim):
        r = l0 * float(np.sqrt(sum(o * o for o in offset)))
        if 0.0 < r < re:
            total += 1.0 / r
    return total


@njit(cache=True, parallel=PARALLEL, fastmath=FASTMATH)
def mps_laplacian(position, field, kind, indptr, indices, re, n0, lam):
    """MPS Laplacian <lap phi>_i = 2d/(lambda n0) sum_j (phi_j - phi_i) w_ij (section 3).

    ``field`` has shape (N, m), m <= 3: each column is differentiated
    independently (a velocity field gives the viscous term). All kinds are
    neighbours (walls and dummies carry their own, zero, velocity); only fluid
    rows are computed. The sums run in scalar accumulators (one per column, behind
    tests that do not change in the loop), so that the pair loop runs in SIMD lanes.
    """
    n, d = position.shape
    m = field.shape[1]
    if m > 3:
        raise ValueError("mps_laplacian: at most 3 field components")
    out = np.zeros((n, m))
    c = 2.0 * d / (lam * n0)
    for i in prange(n):
        if kind[i] != FLUID:
            continue
        wsum = 0.0
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for p in range(indptr[i], indptr[i + 1]):
            j = indices[p]
            w = mps_weight(squared_distance(position, i, j), re)
            wsum += w
            s0 += w * field[j, 0]  # sum_j w_ij phi_j first
            if m > 1:
                s1 += w * field[j, 1]
            if m > 2:
                s2 += w * field[j, 2]
        out[i, 0] = c * (s0 - wsum * field[i, 0])
        if m > 1:
            out[i, 1] = c * (s1 - wsum * field[i, 1])
        if m > 2:
            out[i, 2] = c * (s2 - wsum * field[i, 2])
    return out


@njit(cache=True, inline="always")
def solve_corrected(m, s, d, n0, min_quality):
    """C_i s with C_i = M_i^{-1}, M_i = sum_j w_ij (r_ij x r_ij) / r_ij^2 (the moment
    tensor, ``m`` = (xx, xy, xz, yy, yz, zz)) and s = sum_j f_ij r_ij w_ij / r_ij^2,
    or the uncorrected (d / n0) s where M_i is near singular.

    Near singular means det M = 0 or q = det M / (tr M / d)^d < ``min_quality`` (q is 1
    for an isotropic M, the full lattice support, and 0 for a rank-deficient one: a
    particle with its neighbours on a line, or none); NaN compares false, so it falls
    back too.
    """
    mxx, mxy, mxz, myy, myz, mzz = m
    sx, sy, sz = s
    if d == 1:
        det = mxx
    elif d == 2:
        det = mxx * myy - mxy * mxy
    else:
        cxx = myy * mzz - myz * myz
        cxy = mxz * myz - mxy * mzz
        cxz = mxy * myz - mxz * myy
        det = mxx * cxx + mxy * cxy + mxz * cxz
    trace = (mxx + myy + mzz) / d
    if not (det > 0.0) & (det >= min_quality * trace**d):
        c = d / n0
        return c * sx, c * sy, c * sz
    if d == 1:
        return sx / det, 0.0, 0.0
    if d == 2:
        return (myy * sx - mxy * sy) / det, (mxx * sy - mxy * sx) / det, 0.0
    cyy = mxx * mzz - mxz * mxz
    cyz = mxy * mxz - mxx * myz
    czz = mxx * myy - mxy * mxy
    return ((cxx * sx + cxy * sy + cxz * sz) / det, (cxy * sx + cyy * sy + cyz * sz) / det,
            (cxz * sx + cyz * sy + czz * sz) / det)


@njit(cache=True, parallel=PARALLEL, fastmath=FASTMATH)
def mps_gradient(position, pressure, kind, indptr, indices, re, n0, form=GRADIENT_MPS,
                 corrected=False, min_quality=0.0):
    """MPS pressure gradient (section 3) in the numerator ``form`` chosen, with the
    corrective matrix or without. Fluid and wall neighbours (dummies excluded); only
    fluid rows are computed.

    Uncorrected: <grad p>_i = (d/n0) sum_j f_ij (r_j - r_i) w_ij / |r_j - r_i|^2, with
    the pair numerator f_ij of the form

    * GRADIENT_MPS: p_j - p_hat_i, p_hat_i = min(p_i, min_j p_j) over the neighbours
      within r_e (Koshizuka, Nobe & Oka 1998); 0 for a constant field, edges included;
    * GRADIENT_CMPS: (p_j - p_hat_j) + (p_i - p_hat_i) (Khayyer & Gotoh 2008, CMPS):
      symmetric in i and j, so the pair forces are antisymmetric and the uncorrected
      sum over a fluid-only set is 0 (linear momentum);
    * GRADIENT_DIFFERENCE: p_j - p_i (Koshizuka & Oka 1996).

    Corrected (``corrected``; Randles & Libersky 1996, Khayyer & Gotoh 2011): the
    factor d/n0 is replaced by the matrix M_i^{-1}, M_i = sum_j w_ij (r_j - r_i) x
    (r_j - r_i) / |r_j - r_i|^2 over the same pairs, which equals (n0/d) I on the full
    lattice (so the two agree there) and makes sum_j (a . r_ji) r_ji w / r^2 -> a exact
    on any support: with GRADIENT_DIFFERENCE the gradient of a linear field is exact to
    round-off wherever M_i is invertible. Where M_i is near singular
    (:func:`solve_corrected`, ``min_quality``) the row keeps d/n0.

    Staged rows (see the module's docstring): the first loop takes the minimum and
    stages r_j - r_i, the neighbour's part of f_ij and r^2 (r_e^2, where w = 0, for a
    dummy and for a coincident particle); the second sums.
    """
    n, d = position.shape
    out = np.zeros((n, d))
    cmps = form == GRADIENT_CMPS
    value = np.empty(n)  # the neighbour's part of f_ij: p_j, or p_j - p_hat_j (CMPS)
    for i in prange(n):
        p_hat = pressure[i]
        if cmps & (kind[i] != DUMMY):
            for p in range(indptr[i], indptr[i + 1]):
                j = indices[p]
                counts = (kind[j] != DUMMY) & (squared_distance(position, i, j) < re * re)
                p_hat = min(p_hat, pressure[j] if counts else p_hat)
        value[i] = pressure[i] - p_hat if cmps else pressure[i]
    longest = max_row_length(indptr)
    for i in prange(n):
        if kind[i] != FLUID:
            continue
        bx = np.empty(longest)
        by = np.empty(longest)
        bz = np.empty(longest)
        r2 = np.empty(longest)
        p_j = np.empty(longest)
        lo = indptr[i]
        m = indptr[i + 1] - lo
        p_hat = pressure[i]
        for k in range(m):
            j = indices[lo + k]
            dx, dy, dz = pair_difference(position, i, j)
            dist2 = dx * dx + dy * dy + dz * dz
            counts = (kind[j] != DUMMY) & (dist2 < re * re)
            p_hat = min(p_hat, pressure[j] if counts else p_hat)
            bx[k] = dx
            by[k] = dy
            bz[k] = dz
            r2[k] = re * re if (kind[j] == DUMMY) | (dist2 == 0.0) else dist2
            p_j[k] = value[j]
        # the row's part of f_ij: -p_hat_i (MPS), p_i - p_hat_i (CMPS) or -p_i
        offset = value[i] if cmps else (-p_hat if form == GRADIENT_MPS else -pressure[i])
        gx = 0.0
        gy = 0.0
        gz = 0.0
        for k in range(m):
            # w_ij / r^2 = (r_e / r - 1) / r^2 = (r_e - r) / (r r^2) on 0 < r < r_e
            r = np.sqrt(r2[k])
            f = (p_j[k] + offset) * (re - r) / (r * r2[k])
            f = f if r2[k] < re * re else 0.0
            gx += f * bx[k]
            gy += f * by[k]
            gz += f * bz[k]
        if corrected:
            mxx = 0.0
            mxy = 0.0
            mxz = 0.0
            myy = 0.0
            myz = 0.0
            mzz = 0.0
            for k in range(m):
                r = np.sqrt(r2[k])
                c = (re - r) / (r * r2[k])
                c = c if r2[k] < re * re else 0.0
                mxx += c * bx[k] * bx[k]
                mxy += c * bx[k] * by[k]
                mxz += c * bx[k] * bz[k]
                myy += c * by[k] * by[k]
                myz += c * by[k] * bz[k]
                mzz += c * bz[k] * bz[k]
            gx, gy, gz = solve_corrected((mxx, mxy, mxz, myy, myz, mzz), (gx, gy, gz), d,
                                          n0, min_quality)
        else:
            gx *= d / n0
            gy *= d / n0
            gz *= d / n0
        out[i, 0] = gx
        if d > 1:
            out[i, 1] = gy
        if d > 2:
            out[i, 2] = gz
    return out


@njit(cache=True, parallel=PARALLEL, fastmath=FASTMATH)
def sph_gradient(position, field, kind, density, indptr, indices, h, alpha, mass, form):
    """SPH gradient of a scalar field (section 6, "discrete adjoints"); fluid rows only.

    * difference (form 0): G_i = (1/rho_i) sum_j m (phi_j - phi_i) grad_i W_ij
    * symmetric  (form 1): G_i = rho_i sum_j m (phi_i/rho_i^2 + phi_j/rho_j^2) grad_i W_ij

    Fluid and wall neighbours (dummies excluded).
    """
    n, d = position.shape
    out = np.zeros((n, d))
    for i in prange(n):
        if kind[i] != FLUID:
            continue
        rho_i = density[i]
        for p in range(indptr[i], indptr[i + 1]):
            j = indices[p]
            if kind[j] == DUMMY:
                continue
            f = mass * quadratic_dw_over_r(np.sqrt(squared_distance(position, i, j)), h, alpha)
            if form == GRADIENT_DIFFERENCE:
                f *= (field[j] - field[i]) / rho_i
            else:
                rho_j = density[j]
                f *= rho_i * (field[i] / (rho_i * rho_i) + field[j] / (rho_j * rho_j))
            for k in range(d):
                out[i, k] += f * (position[i, k] - position[j, k])
    return out


@njit(cache=True, parallel=PARALLEL, fastmath=FASTMATH)
def collision(position, velocity, kind, indptr, indices, distance, restitution, dt):
    """Collision model of MPS-Basic (section 3) on fluid-fluid and fluid-wall pairs.

    For approaching pairs closer than ``distance`` the relative normal velocity
    of fluid particle i is reduced: u_i -= (1+e)/2 [(u_i - u_j).e] e, and its
    position is shifted by the velocity change times dt. All pairs see the
    velocities from before the collision step, so the result does not depend
    on the particle order. Updates ``position`` and ``velocity`` in place and
    returns the number of contacts (fluid particle, neighbour): a fluid-fluid pair
    counts twice, a fluid-wall pair once.
    """
    n, d = position.shape
    du = np.zeros((n, d))
    hits = np.zeros(n, dtype=np.int64)
    d2max = distance * distance
    for i in prange(n):
        if kind[i] != FLUID:
            continue
        for p in range(indptr[i], indptr[i + 1]):
            j = indices[p]
            if kind[j] == DUMMY:
                continue
            r2 = squared_distance(position, i, j)
            if r2 >= d2max or r2 == 0.0:
                continue
            r = np.sqrt(r2)
            approach = 0.0
            for k in range(d):
                approach += (velocity[i, k] - velocity[j, k]) * (position[j, k] - position[i, k])
            approach /= r
            if approach <= 0.0:
                continue
            hits[i] += 1
            c = 0.5 * (1.0 + restitution) * approach / r
            for k in range(d):
                du[i, k] -= c * (position[j, k] - position[i, k])
    for i in prange(n):
        for k in range(d):
            velocity[i, k] += du[i, k]
            position[i, k] += du[i, k] * dt
    total = 0
    for i in range(n):  # a loop, not hits.sum(): numba's sum would be compiled too
        total += hits[i]
    return total
