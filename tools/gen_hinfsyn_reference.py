"""Reference cases for `flexdamp_design::hinfsyn`: the optimal discrete-time H-infinity level
gamma_opt of random generalized plants, found by bisection on SLICOT's SB10DD (through
slycot), an implementation independent of ours (SB10DD follows Green & Limebeer through its
own sequence of SVD-based normalizations and Riccati solvers). Every controller SB10DD returns
is closed around its plant here and its closed-loop norm checked on a dense frequency grid.

    pip install -r tools/requirements.txt slycot==0.7.1
    python3 tools/gen_hinfsyn_reference.py > shared/design/tests/data/hinfsyn_slicot.json
"""
import json

import numpy as np
import slycot


def plant(rng, n, m1, m2, p1, p2, radius, d11, d22):
    a = rng.standard_normal((n, n))
    a *= radius / max(abs(np.linalg.eigvals(a)))
    b1 = rng.standard_normal((n, m1))
    b2 = rng.standard_normal((n, m2))
    c1 = rng.standard_normal((p1, n))
    c2 = rng.standard_normal((p2, n))
    d11m = d11 * rng.standard_normal((p1, m1))
    d12 = rng.standard_normal((p1, m2))
    d21 = rng.standard_normal((p2, m1))
    d22m = d22 * rng.standard_normal((p2, m2))
    return dict(a=a, b1=b1, b2=b2, c1=c1, d11=d11m, d12=d12, c2=c2, d21=d21, d22=d22m)


def sb10dd(p, gamma):
    n = p["a"].shape[0]
    m1, m2 = p["b1"].shape[1], p["b2"].shape[1]
    p1, p2 = p["c1"].shape[0], p["c2"].shape[0]
    b = np.hstack([p["b1"], p["b2"]])
    c = np.vstack([p["c1"], p["c2"]])
    d = np.block([[p["d11"], p["d12"]], [p["d21"], p["d22"]]])
    try:
        out = slycot.sb10dd(n, m1 + m2, p1 + p2, m2, p2, gamma, p["a"], b, c, d)
    except Exception:
        return None
    return out[1:5]


def closed_loop(p, k):
    ak, bk, ck, dk = k
    nu = p["b2"].shape[1]
    phi = np.linalg.inv(np.eye(nu) - dk @ p["d22"])
    ux, uk, uw = phi @ dk @ p["c2"], phi @ ck, phi @ dk @ p["d21"]
    yx, yk, yw = p["c2"] + p["d22"] @ ux, p["d22"] @ uk, p["d21"] + p["d22"] @ uw
    a = np.block([[p["a"] + p["b2"] @ ux, p["b2"] @ uk], [bk @ yx, ak + bk @ yk]])
    b = np.vstack([p["b1"] + p["b2"] @ uw, bk @ yw])
    c = np.hstack([p["c1"] + p["d12"] @ ux, p["d12"] @ uk])
    d = p["d11"] + p["d12"] @ uw
    return a, b, c, d


def grid_norm(a, b, c, d):
    n = a.shape[0]
    best = 0.0
    for wi in np.linspace(0, np.pi, 4001):
        g = c @ np.linalg.solve(np.exp(1j * wi) * np.eye(n) - a, b) + d
        best = max(best, np.linalg.svd(g, compute_uv=False)[0])
    return best


def feasible(p, gamma):
    k = sb10dd(p, gamma)
    if k is None:
        return False
    a, b, c, d = closed_loop(p, k)
    if max(abs(np.linalg.eigvals(a))) >= 1:
        return False
    return grid_norm(a, b, c, d) < gamma * (1 + 1e-6)


def gamma_opt(p):
    hi = 1.0
    while not feasible(p, hi):
        hi *= 2
    lo = hi / 2
    while feasible(p, lo):
        hi, lo = lo, lo / 2
    while hi / lo > 1 + 1e-5:
        mid = np.sqrt(hi * lo)
        if feasible(p, mid):
            hi = mid
        else:
            lo = mid
    return hi


def main():
    rng = np.random.default_rng(20261218)
    cases = []
    specs = [
        # n, m1, m2, p1, p2, radius, d11 scale, d22 scale
        (2, 1, 1, 1, 1, 0.8, 0.0, 0.0),
        (2, 2, 1, 2, 1, 1.3, 0.0, 0.0),
        (3, 2, 1, 2, 1, 0.9, 0.5, 0.0),
        (4, 2, 1, 2, 1, 1.1, 0.3, 0.4),
        (4, 3, 2, 3, 2, 0.95, 0.2, 0.0),
        (5, 3, 1, 2, 2, 1.05, 0.0, 0.5),
        (6, 3, 2, 3, 2, 0.99, 0.4, 0.3),
        (8, 4, 1, 3, 2, 0.97, 0.2, 0.2),
    ]
    for n, m1, m2, p1, p2, r, d11, d22 in specs:
        p = plant(rng, n, m1, m2, p1, p2, r, d11, d22)
        g = gamma_opt(p)
        cases.append({
            "name": f"n={n} m1={m1} m2={m2} p1={p1} p2={p2} rho(A)={r} D11x{d11} D22x{d22}",
            **{k: v.tolist() for k, v in p.items()},
            "gamma_opt": g,
        })
    json.dump({"generator": "tools/gen_hinfsyn_reference.py (SLICOT SB10DD via slycot 0.7.1, "
               "bisection to 1e-5 on a grid-checked closed loop)", "cases": cases},
              __import__("sys").stdout, indent=1)


if __name__ == "__main__":
    main()
