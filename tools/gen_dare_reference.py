#!/usr/bin/env python3
"""Generate reference data for testing the DARE solver.

Convention (MATLAB / scipy.linalg.solve_discrete_are):

    A'XA - X - (A'XB + S)(B'XB + R)^-1 (B'XA + S') + Q = 0,

X the stabilizing solution (all eigenvalues of A - BK inside the unit disc,
K = (B'XB + R)^-1 (B'XA + S')).

Writes (paths relative to the workspace root):

  shared/design/tests/data/dare_scipy.json
      Seeded random problems solved by scipy.  Only problems whose scipy
      solution has relative residual <= 1e-9 and a stable closed loop are kept.

  shared/design/tests/data/dare_benchmarks.json
      Examples of the DAREX benchmark collection (Benner/Laub/Mehrmann 1995,
      SPC 95_23; updated as DAREX 2.0 by Abels/Benner 1999 and implemented in
      SLICOT as BB02AD).  Example numbers follow BB02AD (NR(1).NR(2)).
      Where the solution is known analytically, "x" is that solution
      (evaluated with 50-digit decimal arithmetic from the float64 data and
      rounded) and "exact" is true; otherwise "x" is scipy's solution and
      "exact" is false.

Matrices are row-major nested lists of float64 values written with Python's
shortest round-trip repr (no rounding).

Usage: python3 tools/gen_dare_reference.py [--out-dir DIR]
(DIR defaults to shared/design/tests/data next to this script's parent directory.)
"""

import argparse
import json
import math
import os
import sys
from decimal import Decimal, getcontext

import numpy as np
import scipy
import scipy.linalg as sla

getcontext().prec = 50

SEED = 20240607
RESIDUAL_TOL = 1e-9
GENERATOR = "tools/gen_dare_reference.py"

DAREX_CITATION = (
    "P. Benner, A.J. Laub, V. Mehrmann, 'A collection of benchmark examples for "
    "the numerical solution of algebraic Riccati equations II: discrete-time "
    "case', TU Chemnitz-Zwickau SPC 95_23, 1995; updated as DAREX 2.0 (J. Abels, "
    "P. Benner, SLICOT Working Note 1999-16) and SLICOT routine BB02AD"
)


# ----------------------------------------------------------------------------
# residual / stability checks
# ----------------------------------------------------------------------------

def _s_or_zero(b, s):
    return np.zeros_like(b) if s is None else s


def dare_residual(a, b, q, r, s, x):
    """Relative Frobenius residual
    ||A'XA - X - (A'XB+S)(B'XB+R)^-1(B'XA+S') + Q|| / (||Q|| + ||A'XA|| + ||X||)."""
    s = _s_or_zero(b, s)
    axa = a.T @ x @ a
    axb_s = a.T @ x @ b + s
    g = b.T @ x @ b + r
    res = axa - x - axb_s @ np.linalg.solve(g, axb_s.T) + q
    den = np.linalg.norm(q) + np.linalg.norm(axa) + np.linalg.norm(x)
    return float(np.linalg.norm(res) / den)


def closed_loop_radius(a, b, r, s, x):
    s = _s_or_zero(b, s)
    k = np.linalg.solve(b.T @ x @ b + r, b.T @ x @ a + s.T)
    return float(np.max(np.abs(np.linalg.eigvals(a - b @ k))))


def scipy_dare(a, b, q, r, s):
    if s is None:
        return sla.solve_discrete_are(a, b, q, r)
    return sla.solve_discrete_are(a, b, q, r, s=s)


def to_list(m):
    m = np.asarray(m, dtype=np.float64)
    if not np.all(np.isfinite(m)):
        raise ValueError("non-finite value in matrix")
    return [[float(v) for v in row] for row in m]


def make_case(name, a, b, q, r, s, x, **extra):
    case = {
        "name": name,
        "a": to_list(a),
        "b": to_list(b),
        "q": to_list(q),
        "r": to_list(r),
        "s": None if s is None else to_list(s),
        "x": to_list(x),
    }
    case.update(extra)
    return case


def write_json(path, header, cases):
    """One case per line: small diffs, still valid JSON."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    head = json.dumps(header)[:-1]  # drop closing brace
    body = ",\n".join(json.dumps(c, allow_nan=False) for c in cases)
    with open(path, "w") as f:
        f.write(head + ', "cases": [\n' + body + "\n]}\n")


# ----------------------------------------------------------------------------
# random problems
# ----------------------------------------------------------------------------

def sym_sqrt(p):
    """Square root factor F with F F' = P for a symmetric PSD P."""
    w, v = np.linalg.eigh((p + p.T) / 2)
    return v * np.sqrt(np.clip(w, 0.0, None))


def random_a(rng, n, kind, rho):
    if kind == "rand":
        a0 = rng.standard_normal((n, n))
        rad = np.max(np.abs(np.linalg.eigvals(a0)))
        return a0 * (rho / rad)
    if kind == "orth":
        # all eigenvalues on the circle of radius rho
        qm, rm = np.linalg.qr(rng.standard_normal((n, n)))
        qm = qm * np.sign(np.diag(rm))
        return rho * qm
    if kind == "nonnormal":
        # upper triangular with prescribed diagonal, strongly non-normal,
        # then an orthogonal similarity
        d = rho * rng.uniform(0.3, 1.0, n)
        d[0] = rho
        d *= rng.choice([-1.0, 1.0], n)
        t = np.triu(rng.standard_normal((n, n)), 1) + np.diag(d)
        qm, _ = np.linalg.qr(rng.standard_normal((n, n)))
        return qm @ t @ qm.T
    raise ValueError(kind)


def symmetrize(m):
    m = np.asarray(m, dtype=np.float64)
    return (m + m.T) / 2


def random_q(rng, n, kind):
    return symmetrize(_random_q(rng, n, kind))


def _random_q(rng, n, kind):
    if kind == "cc":  # C'C + small PSD
        p = max(1, n // 2)
        c = rng.standard_normal((p, n))
        w = rng.standard_normal((n, n))
        return c.T @ c + 1e-6 * (w @ w.T) / n
    if kind == "ccsing":  # C'C only (singular if p < n)
        p = max(1, (n + 2) // 3)
        c = rng.standard_normal((p, n))
        return c.T @ c
    if kind == "psd":  # random full-rank PSD
        w = rng.standard_normal((n, n))
        return w @ w.T / n + 1e-3 * np.eye(n)
    if kind == "eye":
        return np.eye(n)
    raise ValueError(kind)


def random_r(rng, m, kind):
    return symmetrize(_random_r(rng, m, kind))


def _random_r(rng, m, kind):
    if kind == "spd":
        w = rng.standard_normal((m, m))
        return w @ w.T / m + 0.1 * np.eye(m)
    if kind == "eye":
        return np.eye(m)
    if kind == "ill":  # badly scaled, e.g. diag(1e-6, 1e6)
        if m == 1:
            return np.array([[1e-6]])
        return np.diag(np.logspace(-6, 6, m))
    if kind == "illbig":
        if m == 1:
            return np.array([[1e6]])
        return np.diag(np.logspace(6, -6, m))
    if kind == "illrot":  # badly scaled, not diagonal
        qm, _ = np.linalg.qr(rng.standard_normal((m, m)))
        d = np.logspace(-6, 6, m) if m > 1 else np.array([1e-6])
        return (qm * d) @ qm.T
    if kind == "small":
        w = rng.standard_normal((m, m))
        return 1e-4 * (w @ w.T / m + 0.1 * np.eye(m))
    raise ValueError(kind)


def random_s(rng, q, r):
    """S with [Q S; S' R] PSD: S = Fq T Fr', ||T||_2 = 0.9."""
    n, m = q.shape[0], r.shape[0]
    t = rng.standard_normal((n, m))
    t *= 0.9 / np.linalg.norm(t, 2)
    return sym_sqrt(q) @ t @ sym_sqrt(r).T


# (n, m, A kind, spectral radius, Q kind, R kind, with S)
RANDOM_SPECS = [
    (1, 1, "rand", 0.5, "psd", "spd", False),
    (1, 1, "rand", 1.5, "eye", "spd", True),
    (1, 2, "rand", 0.9995, "cc", "ill", False),
    (1, 1, "rand", 3.0, "psd", "illbig", False),
    (2, 1, "rand", 0.8, "cc", "spd", False),
    (2, 1, "orth", 1.0005, "psd", "spd", True),
    (2, 2, "rand", 2.0, "ccsing", "ill", False),
    (3, 1, "rand", 0.99, "cc", "eye", False),
    (3, 2, "nonnormal", 1.2, "psd", "spd", True),
    (3, 3, "orth", 0.9992, "cc", "spd", False),
    (4, 1, "rand", 1.0008, "ccsing", "spd", False),
    (4, 2, "rand", 0.6, "cc", "ill", True),
    (5, 2, "rand", 1.3, "psd", "illrot", False),
    (5, 3, "nonnormal", 0.95, "cc", "spd", False),
    (6, 1, "rand", 2.5, "cc", "small", False),
    (6, 2, "orth", 1.0, "psd", "spd", True),
    (7, 3, "rand", 0.9999, "cc", "spd", False),
    (8, 2, "rand", 1.1, "ccsing", "eye", True),
    (8, 4, "nonnormal", 0.7, "psd", "ill", False),
    (9, 1, "rand", 0.3, "psd", "spd", False),
    (10, 2, "rand", 1.0002, "cc", "spd", False),
    (10, 3, "orth", 0.9995, "cc", "illrot", True),
    (12, 2, "rand", 1.5, "psd", "spd", False),
    (12, 4, "rand", 0.9, "cc", "spd", True),
    (14, 3, "nonnormal", 1.05, "cc", "spd", False),
    (15, 2, "rand", 0.9991, "ccsing", "ill", False),
    (16, 4, "rand", 1.8, "psd", "eye", True),
    (18, 1, "rand", 0.85, "cc", "spd", False),
    (20, 2, "orth", 1.0003, "psd", "spd", False),
    (20, 3, "rand", 1.2, "cc", "illbig", True),
    (22, 4, "rand", 0.99, "psd", "spd", False),
    (24, 2, "nonnormal", 0.95, "cc", "spd", True),
    (25, 3, "rand", 1.0007, "cc", "spd", False),
    (28, 4, "rand", 1.4, "ccsing", "spd", False),
    (30, 1, "rand", 0.9, "psd", "spd", False),
    (30, 2, "rand", 1.0001, "cc", "ill", True),
    (30, 4, "orth", 0.9994, "psd", "spd", False),
    (30, 3, "rand", 2.0, "cc", "spd", True),
    (40, 2, "rand", 0.98, "cc", "spd", False),
    (45, 3, "rand", 1.0006, "psd", "spd", True),
    (50, 4, "rand", 1.1, "cc", "spd", False),
    (60, 2, "rand", 0.95, "psd", "spd", False),
]


def rho_class(rho):
    if abs(rho - 1.0) <= 1e-3:
        return "marginal"
    return "stable" if rho < 1.0 else "unstable"


def gen_random_cases():
    cases = []
    dropped = []
    print("== random cases (scipy %s) ==" % scipy.__version__)
    for idx, (n, m, akind, rho, qkind, rkind, with_s) in enumerate(RANDOM_SPECS):
        rng = np.random.default_rng([SEED, idx])
        a = random_a(rng, n, akind, rho)
        b = rng.standard_normal((n, m))
        q = random_q(rng, n, qkind)
        r = random_r(rng, m, rkind)
        s = random_s(rng, q, r) if with_s else None
        name = "rand%02d_n%d_m%d_%s_%s_rho%g_q%s_r%s%s" % (
            idx, n, m, rho_class(rho), akind, rho, qkind, rkind, "_s" if with_s else "")
        try:
            x = scipy_dare(a, b, q, r, s)
            res = dare_residual(a, b, q, r, s, x)
            cl = closed_loop_radius(a, b, r, s, x)
        except (np.linalg.LinAlgError, ValueError) as e:
            print("  DROP %-55s scipy failed: %s" % (name, e))
            dropped.append(name)
            continue
        ok = res <= RESIDUAL_TOL and cl < 1.0
        print("  %s %-55s rel_residual=%.3e closed_loop_radius=%.6f"
              % ("keep" if ok else "DROP", name, res, cl))
        if not ok:
            dropped.append(name)
            continue
        cases.append(make_case(name, a, b, q, r, s, x))
    print("  kept %d, dropped %d" % (len(cases), len(dropped)))
    return cases


# ----------------------------------------------------------------------------
# DAREX / BB02AD benchmark examples
# ----------------------------------------------------------------------------

def D(v):
    """Exact decimal value of a float64."""
    return Decimal(float(v))


def dfloat(d):
    """Correctly rounded float64 of a Decimal."""
    return float(d)


def householder3():
    """V = I - (2/3) 1 1' (symmetric orthogonal), as used in DAREX Ex. 2.4."""
    return np.eye(3) - (2.0 / 3.0) * np.ones((3, 3))


def ctqc(c, q0):
    """Q = C' Q0 C, symmetrized (rounding can make the product asymmetric)."""
    return symmetrize(c.T @ q0 @ c).tolist()


def darex_examples():
    """Yield dicts: name, source, a, b, q, r, s, x_exact (or None), note."""
    ex = []

    # --- Example 1.1: Van Dooren 1981, Ex. II: singular R -------------------
    ex.append(dict(
        name="darex_1_1_vandooren_singular_r",
        src="DAREX Example 1.1 (BB02AD NR=1.1; Van Dooren 1981, Ex. II)",
        a=[[2.0, -1.0], [1.0, 0.0]], b=[[1.0], [0.0]],
        q=[[0.0, 0.0], [0.0, 1.0]], r=[[0.0]], s=None,
        x=np.eye(2),
        note="R = 0 (singular); B'XB + R = 1 is invertible"))

    # --- Example 1.2: Ionescu/Weiss 1992: singular R, nonzero S -------------
    ex.append(dict(
        name="darex_1_2_ionescu_weiss_singular_r_s",
        src="DAREX Example 1.2 (BB02AD NR=1.2; Ionescu/Weiss 1992)",
        a=[[0.0, 1.0], [0.0, -1.0]], b=[[1.0, 0.0], [2.0, 1.0]],
        q=(np.array([[-4.0, -4.0], [-4.0, 7.0]]) / 11.0).tolist(),
        r=[[9.0, 3.0], [3.0, 1.0]],
        s=[[3.0, 1.0], [-1.0, 7.0]],
        x=None,
        note="R singular, Q indefinite, nonzero S ([Q S; S' R] is not PSD); "
             "the stabilizing X is indefinite"))

    # --- Example 1.3: Jonckheere 1981 ----------------------------------------
    sqrt5 = Decimal(5).sqrt()
    ex.append(dict(
        name="darex_1_3_jonckheere",
        src="DAREX Example 1.3 (BB02AD NR=1.3; Jonckheere 1981)",
        a=[[0.0, 1.0], [0.0, 0.0]], b=[[0.0], [1.0]],
        q=[[1.0, 2.0], [2.0, 4.0]], r=[[1.0]], s=None,
        x=[[1.0, 2.0], [2.0, dfloat(2 + sqrt5)]],
        note="(A,B) controllable, no solution X <= 0; X = [1 2; 2 2+sqrt(5)]"))

    # --- Example 1.4: Sun 1998: R singular, Q indefinite ---------------------
    # The X returned by BB02AD, diag(1e5, 1e3, 0), does not satisfy the DARE
    # with the data as BB02AD builds it (residual in the (3,3) entry: -9.9).
    # Solving by hand: (A'XA)_33 = A23^2 X22 = 0.1, hence X33 = 0.1 - 10,
    # X22 = 1e3, X11 = 1e5; K = diag(1e5, -8.9)^-1 (B'XA) gives A - BK
    # nilpotent, so X below is the stabilizing solution of these data.
    x33 = dfloat(D(0.01) * D(0.01) * Decimal(1000) - Decimal(10))
    ex.append(dict(
        name="darex_1_4_sun_singular_r",
        src="DAREX Example 1.4 (BB02AD NR=1.4; Sun 1998)",
        a=[[0.0, 0.1, 0.0], [0.0, 0.0, 0.01], [0.0, 0.0, 0.0]],
        b=[[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]],
        q=[[1e5, 0.0, 0.0], [0.0, 1e3, 0.0], [0.0, 0.0, -10.0]],
        r=[[0.0, 0.0], [0.0, 1.0]], s=None,
        x=[[1e5, 0.0, 0.0], [0.0, 1e3, 0.0], [0.0, 0.0, x33]],
        note="R singular, Q indefinite. X derived by hand for these data: "
             "diag(1e5, 1e3, -9.9); the X listed by BB02AD, diag(1e5, 1e3, 0), "
             "leaves a residual of -9.9 in entry (3,3). B'XB + R = diag(1e5, -8.9) "
             "is indefinite"))

    # --- Example 1.5: Ackerson/Fu 1970: satellite control --------------------
    a15 = [[.998, .067, 0, 0], [-.067, .998, 0, 0], [0, 0, .998, .153], [0, 0, -.153, .998]]
    b15 = [[.33e-2, .2e-1], [.1, -.7e-3], [.4e-1, .73e-2], [-.28e-2, .1]]
    q15 = np.zeros((4, 4))
    q15[0, 0] = 1.87
    q15[3, 0] = q15[0, 3] = -.244
    q15[1, 1] = .744
    q15[2, 1] = q15[1, 2] = .205
    q15[2, 2] = .589
    q15[3, 3] = 1.048
    ex.append(dict(
        name="darex_1_5_ackerson_fu_satellite",
        src="DAREX Example 1.5 (BB02AD NR=1.5, data BB02105.dat; Ackerson/Fu 1970)",
        a=a15, b=b15, q=q15.tolist(), r=np.eye(2).tolist(), s=None, x=None,
        note="satellite control problem"))

    # --- Example 1.6: Litkouhi 1983: slow and fast modes ---------------------
    a16 = [[.98475, -.79903e-1, .90540e-3, -.10765e-2],
           [.41588e-1, .99899, -.35855e-1, .12684e-1],
           [-.54662, .44916e-1, -.32991, .19318],
           [.26624e1, -.10045, -.92455, -.26325]]
    b16 = [[.37112e-2, .73610e-3], [-.87051e-1, .93411e-5],
           [-.119844e1, -.41378e-3], [-.31927e1, .92535e-3]]
    ex.append(dict(
        name="darex_1_6_litkouhi_slow_fast",
        src="DAREX Example 1.6 (BB02AD NR=1.6, data BB02106.dat; Litkouhi 1983)",
        a=a16, b=b16, q=(0.01 * np.eye(4)).tolist(), r=np.eye(2).tolist(), s=None,
        x=None, note="system with slow and fast modes"))

    # --- Example 1.7: Lu/Lin 1993, Ex. 4.3 ------------------------------------
    a17 = [[-.6, -2.2, -3.6, -5.400018], [1.0, .6, .8, 3.399982],
           [0.0, 1.0, 1.8, 3.799982], [0.0, 0.0, 0.0, -.999982]]
    b17 = [[1.0, -1.0, -1.0, -1.0], [0.0, 1.0, -1.0, -1.0],
           [0.0, 0.0, 1.0, -1.0], [0.0, 0.0, 0.0, 1.0]]
    c17 = np.array([[1.0, 1.0, 2.0, 4.0], [0.0, 1.0, 1.0, 2.0],
                    [0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 1.0]])
    q017 = np.array([[2.0, -1.0, 0.0, 0.0], [-1.0, 2.0, -1.0, 0.0],
                     [0.0, -1.0, 2.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    ex.append(dict(
        name="darex_1_7_lu_lin",
        src="DAREX Example 1.7 (BB02AD NR=1.7, data BB02107.dat; Lu/Lin 1993, Ex. 4.3)",
        a=a17, b=b17, q=ctqc(c17, q017), r=np.eye(4).tolist(), s=None,
        x=None, note="Q = C' Q0 C"))

    # --- Example 1.8: Gajic/Shen 1993, Sec. 2.7.4: chemical plant ------------
    a18 = [[.95407, .19643e-1, .35970e-2, .67300e-3, .19000e-3],
           [.40849, .41317, .16084, .44679e-1, .11971e-1],
           [.12217, .26326, .36149, .15930, .12383],
           [.41118e-1, .12858, .27209, .21442, .40976],
           [.13050e-2, .58080e-2, .18750e-1, .36162e-1, .94280]]
    b18 = [[.43400e-3, -.12200e-3], [.26606e-1, -.10453e-1], [.37530e-1, -.55100e-1],
           [.36076e-1, -.66000e-1], [.46170e-2, -.91480e-2]]
    ex.append(dict(
        name="darex_1_8_gajic_shen_chemical_plant",
        src="DAREX Example 1.8 (BB02AD NR=1.8, data BB02108.dat; Gajic/Shen 1993, Sec. 2.7.4)",
        a=a18, b=b18, q=np.eye(5).tolist(), r=np.eye(2).tolist(), s=None, x=None,
        note="chemical plant"))

    # --- Example 1.9: Davison/Wang 1974: nonzero S ----------------------------
    a19 = np.zeros((6, 6))
    a19[0, 1] = a19[1, 2] = a19[3, 4] = a19[4, 5] = 1.0
    b19 = np.zeros((6, 2))
    b19[2, 0] = b19[5, 1] = 1.0
    c19 = np.zeros((2, 6))
    c19[0, 0] = c19[0, 1] = c19[1, 3] = 1.0
    c19[1, 4] = -1.0
    s19 = np.zeros((6, 2))
    s19[0, 0] = s19[1, 0] = s19[3, 0] = 1.0
    s19[4, 0] = -1.0
    ex.append(dict(
        name="darex_1_9_davison_wang_s",
        src="DAREX Example 1.9 (BB02AD NR=1.9; Davison/Wang 1974)",
        a=a19.tolist(), b=b19.tolist(), q=ctqc(c19, np.eye(2)),
        r=np.diag([3.0, 1.0]).tolist(), s=s19.tolist(), x=None,
        note="nonzero S; Q = C'C"))

    # --- Example 1.10: Patnaik et al. 1980: tubular ammonia reactor ---------
    a110 = [[8.701e-1, 1.350e-1, 1.159e-2, 5.014e-4, -3.722e-2, 3.484e-4, 0.0, 4.242e-3, 7.249e-3],
            [7.655e-2, 8.974e-1, 1.272e-2, 5.504e-4, -4.016e-2, 3.743e-4, 0.0, 4.530e-3, 7.499e-3],
            [-1.272e-1, 3.575e-1, 8.170e-1, 1.455e-3, -1.028e-1, 9.870e-4, 0.0, 1.185e-2, 1.872e-2],
            [-3.635e-1, 6.339e-1, 7.491e-2, 7.966e-1, -2.735e-1, 2.653e-3, 0.0, 3.172e-2, 4.882e-2],
            [-9.600e-1, 1.6459, -1.289e-1, -5.597e-3, 7.142e-2, 7.108e-3, 0.0, 8.452e-2, 1.259e-1],
            [-6.644e-1, 1.1296e-1, -8.889e-2, -3.854e-3, 8.447e-2, 1.360e-2, 0.0, 1.443e-1, 1.016e-1],
            [-4.102e-1, 6.930e-1, -5.471e-2, -2.371e-3, 6.649e-2, 1.249e-2, 1.063e-4, 9.997e-2, 6.967e-2],
            [-1.799e-1, 3.017e-1, -2.393e-2, -1.035e-3, 6.059e-2, 2.216e-2, 0.0, 2.139e-1, 3.554e-2],
            [-3.451e-1, 5.804e-1, -4.596e-2, -1.989e-3, 1.056e-1, 1.986e-2, 0.0, 2.191e-1, 2.152e-1]]
    b110 = [[4.760e-4, -5.701e-5, -8.368e-3], [8.790e-5, -4.773e-4, -2.730e-4],
            [1.482e-4, -1.312e-3, 8.876e-4], [3.892e-4, -3.513e-3, 2.480e-3],
            [1.034e-3, -9.275e-3, 6.680e-3], [7.203e-4, -6.159e-3, 3.834e-3],
            [4.454e-4, -3.683e-3, 2.029e-3], [1.971e-4, -1.554e-3, 6.937e-4],
            [3.773e-4, -3.028e-3, 1.469e-3]]
    c110 = np.zeros((2, 9))
    c110[0, 0] = c110[1, 4] = 1.0
    ex.append(dict(
        name="darex_1_10_patnaik_ammonia_reactor",
        src="DAREX Example 1.10 (BB02AD NR=1.10, data BB02110.dat; Patnaik et al. 1980)",
        a=a110, b=b110, q=ctqc(c110, 50.0 * np.eye(2)),
        r=np.eye(3).tolist(), s=None, x=None,
        note="tubular ammonia reactor; Q = C' diag(50,50) C"))

    # --- Example 1.11: Sima 1996, Sec. 1.2.2: paper machine, error integrators
    a111 = np.zeros((11, 11))
    for i in range(1, 5):
        a111[i, i - 1] = 1.0
    a111[5, 4] = .222
    a111[5, 5] = .778
    a111[6, 4] = .4
    a111[6, 6] = .6
    a111[7, 7] = 1.372
    a111[7, 8] = -.47
    a111[8, 7] = 1.0
    a111[9, 5] = -15.0
    a111[9, 9] = 1.0
    a111[10, 6] = -7.0
    a111[10, 7] = 5.357
    a111[10, 8] = 3.943
    a111[10, 10] = 1.0
    b111 = np.zeros((11, 2))
    b111[0, 0] = 1.0
    b111[7, 1] = .098
    c111 = np.zeros((4, 11))
    c111[0, 5] = 15.0
    c111[1, 6] = 7.0
    c111[1, 7] = -5.357
    c111[1, 8] = -3.943
    c111[2, 9] = 1.0
    c111[3, 10] = 1.0
    q0_11 = np.diag([.5, 5.0, .5, 5.0])
    ex.append(dict(
        name="darex_1_11_sima_paper_machine_integrators",
        src="DAREX Example 1.11 (BB02AD NR=1.11, data BB02111.dat; Sima 1996, Sec. 1.2.2)",
        a=a111.tolist(), b=b111.tolist(), q=ctqc(c111, q0_11),
        r=np.diag([400.0, 700.0]).tolist(), s=None, x=None,
        note="paper machine model with error integrators; Q = C' Q0 C"))

    # --- Example 1.12: Sima 1996, Ex. 2.6: paper machine with disturbances ---
    a112 = np.zeros((13, 13))
    for i in range(10):
        a112[i, i + 1] = 1.0
    a112[5, 6] = 0.0
    a112[7, 8] = 0.0
    a112[11, 11] = 1.0
    a112[12, 12] = 1.0
    a112[11, 0] = -3.318
    a112[12, 0] = -1.5484
    a112[5, 5] = .7788
    a112[7, 6] = -.4724
    a112[12, 6] = .3981
    a112[7, 7] = 1.3746
    a112[12, 7] = .5113
    a112[12, 8] = 5.7865
    a112[10, 10] = .8071
    b112 = np.zeros((13, 2))
    b112[5, 0] = 1.0
    b112[7, 1] = 1.0
    c112 = np.zeros((4, 13))
    c112[0, 0] = 3.318
    c112[1, 0] = 1.5484
    c112[1, 6] = -.3981
    c112[1, 7] = -.5113
    c112[1, 8] = -5.7865
    c112[2, 11] = 1.0
    c112[3, 12] = 1.0
    ex.append(dict(
        name="darex_1_12_sima_paper_machine_disturbances",
        src="DAREX Example 1.12 (BB02AD NR=1.12; Sima 1996, Ex. 2.6)",
        a=a112.tolist(), b=b112.tolist(), q=ctqc(c112, q0_11),
        r=np.diag([400.0, 700.0]).tolist(), s=None, x=None,
        note="paper machine model with disturbances; Q = C' Q0 C"))

    # Example 1.13 (Katayama et al. 1985 power plant, n = 26) is built from
    # BB02113.dat in _example_1_13() below.
    ex.append(_example_1_13())

    # --- Example 2.1: Laub 1979, Ex. 2: uncontrollable-unobservable data -----
    for rpar in (1e-2, 1.0, 1e2, 1e6):
        t = (1 + (1 + 4 * D(rpar)).sqrt()) / 2
        q21 = [[9.0, 6.0], [6.0, 4.0]]
        x21 = [[dfloat(t * D(v)) for v in row] for row in q21]
        ex.append(dict(
            name="darex_2_1_laub_ex2_r%g" % rpar,
            src="DAREX Example 2.1 (BB02AD NR=2.1; Laub 1979, Ex. 2), r = %g%s"
                % (rpar, " (default)" if rpar == 1e6 else ""),
            a=[[4.0, 3.0], [-4.5, -3.5]], b=[[1.0], [-1.0]],
            q=q21, r=[[rpar]], s=None, x=x21,
            note="uncontrollable-unobservable data; X = (1+sqrt(1+4r))/2 * Q"))

    # --- Example 2.2: Laub 1979, Ex. 3: increasingly ill-conditioned R -------
    for eps in (1.0, 1e2, 1e4, 1e6):
        ex.append(dict(
            name="darex_2_2_laub_ex3_eps%g" % eps,
            src="DAREX Example 2.2 (BB02AD NR=2.2; Laub 1979, Ex. 3), eps = %g%s"
                % (eps, " (default)" if eps == 1e6 else ""),
            a=[[.9512, 0.0], [0.0, .9048]],
            b=[[4.877, 4.877], [-1.1895, 3.569]],
            q=[[.005, 0.0], [0.0, .02]],
            r=[[1.0 / (3.0 * eps), 0.0], [0.0, 3.0 * eps]], s=None, x=None,
            note="R = diag(1/(3 eps), 3 eps), increasingly ill-conditioned"))

    # --- Example 2.3: increasingly badly scaled as eps -> oo -----------------
    for eps in (0.1234, 1.0, 1e3, 1e6):
        ex.append(dict(
            name="darex_2_3_bad_scaling_eps%g" % eps,
            src="DAREX Example 2.3 (BB02AD NR=2.3), eps = %g%s"
                % (eps, " (default)" if eps == 1e6 else
                   " (SLICOT example program)" if eps == 0.1234 else ""),
            a=[[0.0, eps], [0.0, 0.0]], b=[[0.0], [1.0]],
            q=np.eye(2).tolist(), r=[[1.0]], s=None,
            x=[[1.0, 0.0], [0.0, dfloat(1 + D(eps) * D(eps))]],
            note="X = diag(1, 1 + eps^2)"))

    # --- Example 2.4: Petkov et al. 1989: increasingly bad scaling -----------
    v = householder3()
    for eps in (1e-6, 1.0, 1e6):
        a24 = v @ np.diag([0.0, 1.0, 3.0]) @ v
        d = [D(eps),
             D(eps) * (1 + Decimal(5).sqrt()) / 2,
             D(eps) * (9 + Decimal(85).sqrt()) / 2]
        # X = V diag(d) V with V = I - (2/3) 11' (exact rational entries)
        vd = [[(Decimal(1) if i == j else Decimal(0)) - Decimal(2) / Decimal(3)
               for j in range(3)] for i in range(3)]
        x24 = [[dfloat(sum(vd[i][k] * d[k] * vd[k][j] for k in range(3)))
                for j in range(3)] for i in range(3)]
        ex.append(dict(
            name="darex_2_4_petkov_eps%g" % eps,
            src="DAREX Example 2.4 (BB02AD NR=2.4; Petkov et al. 1989), eps = %g%s"
                % (eps, " (default)" if eps == 1e6 else ""),
            a=a24.tolist(), b=np.eye(3).tolist(), q=(eps * np.eye(3)).tolist(),
            r=(eps * np.eye(3)).tolist(), s=None, x=x24,
            note="A = V diag(0,1,3) V, V = I - (2/3)11'; X = V diag(eps, "
                 "eps(1+sqrt5)/2, eps(9+sqrt85)/2) V (A is the float64 rounding "
                 "of V diag(0,1,3) V)"))

    # --- Example 2.5: Pappas et al. 1980: process control of paper machine ---
    for tau in (1e2, 1e4, 1e6, 1e8):
        dd, kk, rr = 1.0, 1.0, 0.25
        tmp = dd / tau
        beta = kk * tmp
        alpha = 1.0 - tmp
        a25 = np.zeros((4, 4))
        a25[0, 0] = alpha
        a25[1, 0] = a25[2, 1] = a25[3, 2] = 1.0
        b25 = np.zeros((4, 1))
        b25[0, 0] = beta
        q25 = np.zeros((4, 4))
        q25[3, 3] = 1.0
        # X = I except X11, the positive root of
        # beta^2 x^2 - (r(alpha^2 - 1) + beta^2) x - r = 0
        al, be, rd = D(alpha), D(beta), D(rr)
        be2 = be * be
        t = rd * (al + 1) * (al - 1) + be2
        disc = (t * t + 4 * be2 * rd).sqrt()
        x11 = (t + disc) / (2 * be2) if t >= 0 else 2 * rd / (disc - t)
        x25 = np.eye(4)
        x25[0, 0] = dfloat(x11)
        ex.append(dict(
            name="darex_2_5_pappas_paper_machine_tau%g" % tau,
            src="DAREX Example 2.5 (BB02AD NR=2.5; Pappas et al. 1980), tau = %g, "
                "D = 1, K = 1, r = 0.25%s" % (tau, " (default)" if tau == 1e8 else ""),
            a=a25.tolist(), b=b25.tolist(), q=q25.tolist(), r=[[rr]], s=None,
            x=x25.tolist(),
            note="alpha = 1 - D/tau, beta = K D/tau; X = I except X11"))

    # --- Example 4.1: Pappas et al. 1980, Ex. 3 (scalable) -------------------
    for n in (5, 10, 20, 50):
        for rpar in ((1.0, 1e-6) if n == 10 else (1.0,)):
            a41 = np.diag(np.ones(n - 1), 1)
            b41 = np.zeros((n, 1))
            b41[n - 1, 0] = 1.0
            ex.append(dict(
                name="darex_4_1_pappas_ex3_n%d_r%g" % (n, rpar),
                src="DAREX Example 4.1 (BB02AD NR=4.1; Pappas et al. 1980, Ex. 3), "
                    "n = %d, r = %g%s" % (n, rpar, " (default r)" if rpar == 1.0 else ""),
                a=a41.tolist(), b=b41.tolist(), q=np.eye(n).tolist(), r=[[rpar]],
                s=None, x=np.diag(np.arange(1.0, n + 1)).tolist(),
                note="A = shift (superdiagonal ones), B = e_n, Q = I; X = diag(1..n)"))
    return ex


def _example_1_13():
    """DAREX Example 1.13: power plant model (Katayama et al. 1985), n = 26,
    m = 6, p = 12, from BB02113.dat: A0 (20x20), B0 (20x6), C0 (6x20),
    Q0 = diag(0 x6, 2,1,3,3,4,1), R = diag(.1,.1,10,.1,10,1);
    A = [A0 0; -C0 I6], B = [B0; 0], C = [C0 0; 0 I6], Q = C' Q0 C."""
    a0 = np.zeros((20, 20))
    # nonzero entries of A0, (row, col, value), 1-based
    a0_nz = [
        (1, 2, -.4607), (1, 4, .0045), (1, 6, .1304), (1, 8, .0731), (1, 10, .0608),
        (1, 12, .0178), (1, 14, .0067), (1, 16, -.0090),
        (2, 1, 1.0), (2, 2, 1.4269), (2, 4, .0034), (2, 6, -.1702), (2, 8, -.0728),
        (2, 10, -.0527), (2, 12, -.0595), (2, 14, .0011), (2, 16, .0065),
        (3, 2, .0179), (3, 4, -.1242), (3, 6, -.1065), (3, 8, -.0351), (3, 10, -.0603),
        (3, 12, -.0939), (3, 14, .0004), (3, 16, .0693),
        (4, 2, -.0090), (4, 3, 1.0), (4, 4, 1.0126), (4, 6, .2113), (4, 8, .0411),
        (4, 10, .0543), (4, 12, .0521), (4, 14, .0013), (4, 16, -.0728),
        (5, 2, .0406), (5, 4, -.2096), (5, 6, -.0777), (5, 8, .0492), (5, 10, -.0334),
        (5, 12, -.0421), (5, 14, -.0082), (5, 16, -.1448),
        (6, 2, -.0431), (6, 4, .1458), (6, 5, 1.0), (6, 6, 1.1320), (6, 8, -.0392),
        (6, 10, .0343), (6, 12, .0290), (6, 14, .0002), (6, 16, .1535),
        (7, 2, .1253), (7, 4, .1610), (7, 6, .0953), (7, 8, -.6278), (7, 10, -.0066),
        (7, 12, .0144), (7, 14, .0047), (7, 16, .1116),
        (8, 2, -.1222), (8, 4, -.2340), (8, 6, -.0159), (8, 7, 1.0), (8, 8, 1.5797),
        (8, 10, .0551), (8, 12, -.0192), (8, 14, -.0004), (8, 16, -.1173),
        (9, 2, .0086), (9, 4, -.1020), (9, 6, -.1038), (9, 8, .0057), (9, 10, .1812),
        (9, 12, -.0301), (9, 14, .0048), (9, 16, -.0517),
        (10, 2, -.0094), (10, 4, .1284), (10, 6, .0851), (10, 8, -.0079), (10, 9, 1.0),
        (10, 10, .7771), (10, 12, .0253), (10, 14, .0081), (10, 16, .0529),
        (11, 2, .0095), (11, 4, -.0669), (11, 6, -.0342), (11, 8, .0658), (11, 10, -.0341),
        (11, 12, .2095), (11, 14, .0107), (11, 16, .0923),
        (12, 2, .0237), (12, 4, .0813), (12, 6, .0268), (12, 8, -.0848), (12, 10, .0164),
        (12, 11, 1.0), (12, 12, .6173), (12, 14, -.0138), (12, 16, -.0945),
        (13, 2, .0189), (13, 4, -.3275), (13, 6, -.1496), (13, 8, .0689), (13, 10, -.1201),
        (13, 12, .1359), (13, 14, .3119), (13, 16, -.0085),
        (14, 2, -.0059), (14, 4, .2417), (14, 6, .1944), (14, 8, -.0739), (14, 10, .3157),
        (14, 12, .1776), (14, 13, 1.0), (14, 14, .3995), (14, 16, .0516),
        (15, 2, -.0373), (15, 4, .0986), (15, 6, -.1332), (15, 8, .0657), (15, 10, -.0546),
        (15, 12, .0440), (15, 14, -.0111), (15, 16, -.0391),
        (16, 2, .0610), (16, 4, -.0931), (16, 6, .1297), (16, 8, -.0714), (16, 10, .0254),
        (16, 12, -.0848), (16, 14, .0055), (16, 15, 1.0), (16, 16, 1.0233),
        (17, 18, -.1228), (17, 20, 2.0351),
        (18, 17, 1.0), (18, 18, .8965), (18, 20, 3.0747),
        (19, 18, -.0041), (19, 20, .2600),
        (20, 18, .0042), (20, 19, 1.0), (20, 20, .1704),
    ]
    for i, j, val in a0_nz:
        a0[i - 1, j - 1] = val
    b0 = np.array([
        [-.0026, .1205, -.0022, -.0603, .0091, -.0362],
        [.0010, -.0096, .0038, -.0378, .0004, .0019],
        [-.0025, .0800, -.0014, -.0647, .0188, .0001],
        [-.0011, .0399, .0034, -.0165, .0057, .0087],
        [-.0014, .0547, -.0205, -.0001, .0070, -.0005],
        [-.0004, .0105, .0056, -.0131, -.0014, .0023],
        [-.0086, .0656, .0191, -.0307, -.0617, .0095],
        [-.0101, .2088, -.0095, -.0300, .0038, .0086],
        [-.0033, -.0021, -.0294, -.0086, .0035, -.0007],
        [.0013, .0050, .0187, -.0022, -.0013, .0002],
        [.0081, .0446, -.0092, .0964, .0258, -.0081],
        [.0244, .1400, .0039, -.5574, -.0419, .0152],
        [.0147, -.1752, -.0013, -1.2201, -.0057, -.0014],
        [.0103, .2547, .0006, 1.9353, -.0402, .0117],
        [.0008, .1287, .0077, -.1102, .0106, .0075],
        [.0006, .0210, .0002, .0126, .0066, .0004],
        [.0000, .0901, -.0152, .0000, -.2026, .0000],
        [.0000, .0810, .0026, .0000, -.0255, .0000],
        [.0000, .0544, .0011, .0000, -.0037, .0000],
        [.0000, -.0668, -.0035, .0000, .0039, .0000],
    ])
    c0 = np.zeros((6, 20))
    for i, j in enumerate((2, 4, 12, 14, 16, 18)):
        c0[i, j - 1] = 1.0
    n = 26
    a = np.zeros((n, n))
    a[:20, :20] = a0
    a[20:, :20] = -c0
    a[20:, 20:] = np.eye(6)
    b = np.zeros((n, 6))
    b[:20, :] = b0
    c = np.zeros((12, n))
    c[:6, :20] = c0
    c[6:, 20:] = np.eye(6)
    q0 = np.diag([0.0] * 6 + [2.0, 1.0, 3.0, 3.0, 4.0, 1.0])
    r = np.diag([.1, .1, 10.0, .1, 10.0, 1.0])
    return dict(
        name="darex_1_13_katayama_power_plant",
        src="DAREX Example 1.13 (BB02AD NR=1.13, data BB02113.dat; Katayama et al. 1985)",
        a=a.tolist(), b=b.tolist(), q=ctqc(c, q0), r=r.tolist(), s=None,
        x=None, note="power plant model with integrators; Q = C' Q0 C")


def gen_benchmark_cases():
    cases = []
    print("== DAREX benchmark examples ==")
    for e in darex_examples():
        a, b, q, r = (np.array(e[k], dtype=np.float64) for k in ("a", "b", "q", "r"))
        s = None if e["s"] is None else np.array(e["s"], dtype=np.float64)
        exact = e["x"] is not None
        try:
            xs = scipy_dare(a, b, q, r, s)
            res_s = dare_residual(a, b, q, r, s, xs)
        except (np.linalg.LinAlgError, ValueError) as err:
            xs, res_s = None, float("nan")
            print("  (scipy failed on %s: %s)" % (e["name"], err))
        if exact:
            x = np.array(e["x"], dtype=np.float64)
        else:
            if xs is None:
                print("  DROP %-48s no exact X and scipy failed" % e["name"])
                continue
            x = xs
        try:
            res = dare_residual(a, b, q, r, s, x)
            cl = closed_loop_radius(a, b, r, s, x)
        except np.linalg.LinAlgError as err:
            print("  DROP %-48s residual not computable: %s" % (e["name"], err))
            continue
        tol = 1e-12 if exact else RESIDUAL_TOL
        ok = res <= tol and cl < 1.0 and np.allclose(x, x.T, rtol=0, atol=0)
        info = ""
        if exact and xs is not None:
            info = " scipy: rel_residual=%.2e rel_err_vs_exact=%.2e" % (
                res_s, np.linalg.norm(xs - x) / np.linalg.norm(x))
        print("  %s %-48s exact=%-5s rel_residual=%.3e closed_loop_radius=%.6f%s"
              % ("keep" if ok else "DROP", e["name"], exact, res, cl, info))
        if not ok:
            continue
        source = e["src"] + "; " + DAREX_CITATION
        cases.append(make_case(e["name"], a, b, q, r, s, x,
                               source=source, exact=exact, note=e["note"]))
    print("  kept %d" % len(cases))
    return cases


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out-dir", default=os.path.join(here, "..", "shared", "design", "tests", "data"))
    args = ap.parse_args()
    out_dir = os.path.normpath(args.out_dir)

    header = {"generator": GENERATOR, "scipy_version": scipy.__version__,
              "numpy_version": np.__version__}

    rand_cases = gen_random_cases()
    bench_cases = gen_benchmark_cases()

    p1 = os.path.join(out_dir, "dare_scipy.json")
    p2 = os.path.join(out_dir, "dare_benchmarks.json")
    write_json(p1, dict(header, seed=SEED), rand_cases)
    write_json(p2, header, bench_cases)
    for p, c in ((p1, rand_cases), (p2, bench_cases)):
        print("wrote %s (%d cases, %d bytes)" % (p, len(c), os.path.getsize(p)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
