"""Eigenvalues of many small real matrices, compiled.

np.linalg.eigvals on a stack of 8x8 matrices spends most of its time outside the arithmetic
(per-matrix LAPACK call set-up, workspace, copies).  Here the classic EISPACK route runs in
one compiled loop over the stack: balancing (Parlett-Reinsch), reduction to upper Hessenberg
form by stabilised elementary similarity transformations, and the Francis double-shift QR
iteration (hqr), as in Numerical Recipes (2nd ed., 11.5-11.6), transcribed with the same
1-based indices.  Eigenvalues only.  A matrix that does not converge in 30 iterations per
eigenvalue is flagged, and the caller falls back to LAPACK for it.  The compiled loop of the
mode tracking (`track_lines`, for `stability.track`) is here too: `stability` itself imports
no numba, so linearising a model (what checking a study file does) does not load it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

RADIX = 2.0


@njit(cache=True, inline="always")
def _sign(a, b):
    return abs(a) if b >= 0.0 else -abs(a)


@njit(cache=True)
def _balance(a, n):
    sqrdx = RADIX * RADIX
    last = False
    while not last:
        last = True
        for i in range(1, n + 1):
            r = 0.0
            c = 0.0
            for j in range(1, n + 1):
                if j != i:
                    c += abs(a[j, i])
                    r += abs(a[i, j])
            if c != 0.0 and r != 0.0:
                g = r / RADIX
                f = 1.0
                s = c + r
                while c < g:
                    f *= RADIX
                    c *= sqrdx
                g = r * RADIX
                while c > g:
                    f /= RADIX
                    c /= sqrdx
                if (c + r) / f < 0.95 * s:
                    last = False
                    g = 1.0 / f
                    for j in range(1, n + 1):
                        a[i, j] *= g
                    for j in range(1, n + 1):
                        a[j, i] *= f


@njit(cache=True)
def _elmhes(a, n):
    for m in range(2, n):
        x = 0.0
        i = m
        for j in range(m, n + 1):
            if abs(a[j, m - 1]) > abs(x):
                x = a[j, m - 1]
                i = j
        if i != m:
            for j in range(m - 1, n + 1):
                a[i, j], a[m, j] = a[m, j], a[i, j]
            for j in range(1, n + 1):
                a[j, i], a[j, m] = a[j, m], a[j, i]
        if x != 0.0:
            for i in range(m + 1, n + 1):
                y = a[i, m - 1]
                if y != 0.0:
                    y /= x
                    a[i, m - 1] = y
                    for j in range(m, n + 1):
                        a[i, j] -= y * a[m, j]
                    for j in range(1, n + 1):
                        a[j, m] += y * a[j, i]


@njit(cache=True)
def _hqr(a, n, wr, wi):
    """Eigenvalues of the upper Hessenberg a[1:n+1, 1:n+1] (destroyed).  False if an
    eigenvalue did not converge."""
    anorm = 0.0
    for i in range(1, n + 1):
        for j in range(max(i - 1, 1), n + 1):
            anorm += abs(a[i, j])
    nn = n
    t = 0.0
    x = y = z = w = p = q = r = s = 0.0
    while nn >= 1:
        its = 0
        while True:
            lo = 1
            for ll in range(nn, 1, -1):
                s = abs(a[ll - 1, ll - 1]) + abs(a[ll, ll])
                if s == 0.0:
                    s = anorm
                if abs(a[ll, ll - 1]) + s == s:
                    a[ll, ll - 1] = 0.0
                    lo = ll
                    break
            x = a[nn, nn]
            if lo == nn:
                wr[nn] = x + t
                wi[nn] = 0.0
                nn -= 1
            else:
                y = a[nn - 1, nn - 1]
                w = a[nn, nn - 1] * a[nn - 1, nn]
                if lo == nn - 1:
                    p = 0.5 * (y - x)
                    q = p * p + w
                    z = math.sqrt(abs(q))
                    x += t
                    if q >= 0.0:
                        z = p + _sign(z, p)
                        wr[nn - 1] = x + z
                        wr[nn] = x + z
                        if z != 0.0:
                            wr[nn] = x - w / z
                        wi[nn - 1] = 0.0
                        wi[nn] = 0.0
                    else:
                        wr[nn - 1] = x + p
                        wr[nn] = x + p
                        wi[nn - 1] = -z
                        wi[nn] = z
                    nn -= 2
                else:
                    if its == 30:
                        return False
                    if its == 10 or its == 20:  # exceptional shift
                        t += x
                        for i in range(1, nn + 1):
                            a[i, i] -= x
                        s = abs(a[nn, nn - 1]) + abs(a[nn - 1, nn - 2])
                        x = 0.75 * s
                        y = x
                        w = -0.4375 * s * s
                    its += 1
                    m = nn - 2
                    while m >= lo:
                        z = a[m, m]
                        r = x - z
                        s = y - z
                        p = (r * s - w) / a[m + 1, m] + a[m, m + 1]
                        q = a[m + 1, m + 1] - z - r - s
                        r = a[m + 2, m + 1]
                        s = abs(p) + abs(q) + abs(r)
                        p /= s
                        q /= s
                        r /= s
                        if m == lo:
                            break
                        u = abs(a[m, m - 1]) * (abs(q) + abs(r))
                        v = abs(p) * (abs(a[m - 1, m - 1]) + abs(z) + abs(a[m + 1, m + 1]))
                        if u + v == v:
                            break
                        m -= 1
                    for i in range(m + 2, nn + 1):
                        a[i, i - 2] = 0.0
                        if i != m + 2:
                            a[i, i - 3] = 0.0
                    for k in range(m, nn):
                        if k != m:
                            p = a[k, k - 1]
                            q = a[k + 1, k - 1]
                            r = 0.0
                            if k != nn - 1:
                                r = a[k + 2, k - 1]
                            x = abs(p) + abs(q) + abs(r)
                            if x != 0.0:
                                p /= x
                                q /= x
                                r /= x
                        s = _sign(math.sqrt(p * p + q * q + r * r), p)
                        if s != 0.0:
                            if k == m:
                                if lo != m:
                                    a[k, k - 1] = -a[k, k - 1]
                            else:
                                a[k, k - 1] = -s * x
                            p += s
                            x = p / s
                            y = q / s
                            z = r / s
                            q /= p
                            r /= p
                            for j in range(k, nn + 1):
                                p = a[k, j] + q * a[k + 1, j]
                                if k != nn - 1:
                                    p += r * a[k + 2, j]
                                    a[k + 2, j] -= p * z
                                a[k + 1, j] -= p * y
                                a[k, j] -= p * x
                            mmin = nn if nn < k + 3 else k + 3
                            for i in range(lo, mmin + 1):
                                p = x * a[i, k] + y * a[i, k + 1]
                                if k != nn - 1:
                                    p += z * a[i, k + 2]
                                    a[i, k + 2] -= p * r
                                a[i, k + 1] -= p * q
                                a[i, k] -= p
            if not (lo < nn - 1):
                break
    return True


@njit(cache=True)
def eigvals_stack(A):
    """Eigenvalues of each real matrix of the stack A (m, n, n): (m, n) complex, and a flag
    per matrix that is False where the QR iteration did not converge."""
    m, n, _ = A.shape
    out = np.empty((m, n), dtype=np.complex128)
    ok = np.ones(m, dtype=np.bool_)
    a = np.empty((n + 1, n + 1))
    wr = np.empty(n + 1)
    wi = np.empty(n + 1)
    for k in range(m):
        for i in range(n):
            for j in range(n):
                a[i + 1, j + 1] = A[k, i, j]
        _balance(a, n)
        _elmhes(a, n)
        if not _hqr(a, n, wr, wi):
            ok[k] = False
            continue
        for i in range(n):
            out[k, i] = complex(wr[i + 1], wi[i + 1])
    return out, ok


def eigvals(A: np.ndarray) -> np.ndarray:
    """Like np.linalg.eigvals for a stack of real square matrices (any leading shape), in one
    compiled loop; LAPACK only for the (rare) matrices whose QR iteration stalls."""
    A = np.asarray(A, dtype=np.float64)
    shape = A.shape
    flat = np.ascontiguousarray(A.reshape((-1,) + shape[-2:]))
    w, ok = eigvals_stack(flat)
    if not ok.all():
        w[~ok] = np.linalg.eigvals(flat[~ok])
    return w.reshape(shape[:-1])


@njit(cache=True)
def _qep(m, K, C, dofs, a, wr, wi, out):
    """Eigenvalues of the quadratic problem of the DOFs `dofs` (a decoupled block of nd) into
    out[:2 nd] (the caller passes the slice: constant nd and offset arguments would compile a
    copy of this function per block size).  Undamped blocks (C = 0) need only the nd x nd problem
    lambda^2 = eig(-M^-1 K); damped ones the 2nd x 2nd companion form.  The block is made
    dimensionless first: rotations measured as lengths (radius of gyration about DOF 0 of
    the full model), time in units of 1/w0 with w0 from the stiffest diagonal term."""
    nd = dofs.shape[0]
    w2 = 0.0
    damped = False
    for ii in range(nd):
        i = dofs[ii]
        w2 = max(w2, abs(K[i, i] / m[i]))
        for jj in range(nd):
            if C[i, dofs[jj]] != 0.0:
                damped = True
    if w2 == 0.0:
        w2 = 1.0
    w0 = math.sqrt(w2)
    sc0 = math.sqrt(m[3] / m[0])
    if nd == 1:
        i = dofs[0]
        # lambda^2 m + lambda c + k = 0, in the scaled variable mu = lambda / w0
        b = C[i, i] / m[i] / w0
        c = K[i, i] / m[i] / w2
        disc = 0.25 * b * b - c
        if disc >= 0.0:
            r = math.sqrt(disc)
            q = -0.5 * b - r if b >= 0 else -0.5 * b + r
            r1 = q
            r2 = c / q if q != 0.0 else 0.0
            out[0] = complex(r1 * w0, 0.0)
            out[1] = complex(r2 * w0, 0.0)
        else:
            r = math.sqrt(-disc)
            out[0] = complex(-0.5 * b * w0, r * w0)
            out[1] = complex(-0.5 * b * w0, -r * w0)
        return True
    n = 2 * nd if damped else nd
    for ii in range(1, n + 1):
        for jj in range(1, n + 1):
            a[ii, jj] = 0.0
    if damped:
        for ii in range(nd):
            a[ii + 1, nd + ii + 1] = 1.0
    for ii in range(nd):
        i = dofs[ii]
        si = sc0 if i == 3 else 1.0
        for jj in range(nd):
            j = dofs[jj]
            sj = sc0 if j == 3 else 1.0
            kij = K[i, j] / m[i] * si / sj / w2
            if damped:
                a[nd + ii + 1, jj + 1] = -kij
                a[nd + ii + 1, nd + jj + 1] = -C[i, j] / m[i] * si / sj / w0
            else:
                a[ii + 1, jj + 1] = -kij
    _balance(a, n)
    _elmhes(a, n)
    if not _hqr(a, n, wr, wi):
        return False
    if damped:
        for ii in range(n):
            out[ii] = complex(wr[ii + 1] * w0, wi[ii + 1] * w0)
    else:
        for ii in range(n):
            z = np.sqrt(complex(wr[ii + 1], wi[ii + 1])) * w0
            out[2 * ii] = z
            out[2 * ii + 1] = -z
    return True


@njit(cache=True)
def quadratic_eigvals(m, K, C):
    """Eigenvalues lambda of det(lambda^2 M + lambda C + K) = 0 for diagonal M (diag m,
    (p, 4)) and K, C (p, 4, 4): the 8 eigenvalues of J = [[0, I], [-M^-1 K, -M^-1 C]] per point.
    Structure is used where it is exact: when DOF 0 (x1) is driven but drives nothing
    (K[1:, 0] = C[1:, 0] = 0, the Coulomb model) it is solved on its own, and undamped blocks
    need only eig(-M^-1 K).  Returns (p, 8) complex [1/s] and a convergence flag per point."""
    npts = m.shape[0]
    out = np.empty((npts, 8), dtype=np.complex128)
    ok = np.ones(npts, dtype=np.bool_)
    a = np.empty((9, 9))
    wr = np.empty(9)
    wi = np.empty(9)
    all4 = np.array([0, 1, 2, 3])
    x1 = np.array([0])
    rest = np.array([1, 2, 3])
    for k in range(npts):
        mk, Kk, Ck = m[k], K[k], C[k]
        if (
            Kk[1, 0] == 0.0
            and Kk[2, 0] == 0.0
            and Kk[3, 0] == 0.0
            and Ck[1, 0] == 0.0
            and Ck[2, 0] == 0.0
            and Ck[3, 0] == 0.0
        ):
            good = _qep(mk, Kk, Ck, x1, a, wr, wi, out[k]) and _qep(mk, Kk, Ck, rest, a, wr, wi, out[k, 2:])
        else:
            good = _qep(mk, Kk, Ck, all4, a, wr, wi, out[k])
        ok[k] = good
    return out, ok


@njit(cache=True)
def track_lines(eig, perms, out, branch):
    """stability.track() on lines (m, n, 4), compiled (the vectorised numpy form it replaces spent ~4 s
    in its Python loop along a 1e6-point map's lines).  The first minimum wins (the first NaN,
    if any), as np.argmin.  The squared distance is re^2 + im^2; numpy's form squared its
    SIMD complex abs, which differs in the last bit, so the two can only part where two
    permutations cost the same to rounding: identical branches on every line of the paper's
    CEA studies and the 1e6-point benchmark map (checked when this replaced it)."""
    m, n = eig.shape[0], eig.shape[1]
    pred = np.empty(4, dtype=np.complex128)
    for line in range(m):
        for b in range(4):
            out[line, 0, b] = eig[line, 0, b]
            branch[line, 0, b] = b
        for i in range(1, n):
            for b in range(4):
                pred[b] = out[line, 0, b] if i == 1 else 2 * out[line, i - 1, b] - out[line, i - 2, b]
            best, best_cost = 0, np.inf
            for k in range(perms.shape[0]):
                c = 0.0
                for b in range(4):
                    d = eig[line, i, perms[k, b]] - pred[b]
                    c += d.real * d.real + d.imag * d.imag
                if np.isnan(c):
                    best = k
                    break
                if c < best_cost:
                    best, best_cost = k, c
            for b in range(4):
                j = perms[best, b]
                out[line, i, b] = eig[line, i, j]
                branch[line, i, j] = b  # inverse permutation: sorted mode j -> branch b
