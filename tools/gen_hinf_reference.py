"""Reference vectors for `flexdamp_design::hinf_norm`: the discrete-time H-infinity norm and
its peak frequency from SLICOT's AB13DD (through slycot), an implementation independent of
ours, each cross-checked here against a dense frequency grid.

    pip install -r tools/requirements.txt slycot==0.7.1
    python3 tools/gen_hinf_reference.py > shared/design/tests/data/hinf_slicot.json
"""
import json

import numpy as np
import slycot


def random_stable(rng, n, m, p, radius):
    a = rng.standard_normal((n, n))
    a *= radius / max(abs(np.linalg.eigvals(a)))
    return a, rng.standard_normal((n, m)), rng.standard_normal((p, n)), rng.standard_normal((p, m))


def lightly_damped(rng, freqs, zeta, m, p):
    """Block-diagonal second-order modes e^{(-zeta w ± j w sqrt(1-zeta^2))}, mixed by a
    random similarity: sharp peaks a grid can miss."""
    blocks = []
    for w in freqs:
        r = np.exp(-zeta * w)
        th = w * np.sqrt(1 - zeta**2)
        blocks.append(r * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]))
    n = 2 * len(freqs)
    a = np.zeros((n, n))
    for i, blk in enumerate(blocks):
        a[2 * i:2 * i + 2, 2 * i:2 * i + 2] = blk
    t = rng.standard_normal((n, n)) + 3 * np.eye(n)
    a = t @ a @ np.linalg.inv(t)
    return a, rng.standard_normal((n, m)), rng.standard_normal((p, n)), np.zeros((p, m))


def grid_peak(a, b, c, d):
    w = np.linspace(0, np.pi, 20001)
    n = a.shape[0]
    best = (-1.0, 0.0)
    for wi in w:
        g = c @ np.linalg.solve(np.exp(1j * wi) * np.eye(n) - a, b) + d
        s = np.linalg.svd(g, compute_uv=False)[0]
        if s > best[0]:
            best = (s, wi)
    return best


def main():
    rng = np.random.default_rng(20261217)
    cases = []
    systems = []
    for n, m, p, r in [(1, 1, 1, 0.5), (2, 1, 1, 0.9), (3, 2, 1, 0.7), (4, 1, 2, 0.95),
                       (5, 2, 2, 0.8), (6, 3, 2, 0.99), (8, 2, 3, 0.9), (10, 2, 2, 0.97)]:
        systems.append((f"random n={n} m={m} p={p} rho={r}", *random_stable(rng, n, m, p, r)))
    systems.append(("lightly damped, two modes, zeta=0.01",
                    *lightly_damped(rng, [0.05, 0.4], 0.01, 1, 1)))
    systems.append(("lightly damped, three modes, zeta=0.002, 2x2",
                    *lightly_damped(rng, [0.02, 0.3, 1.1], 0.002, 2, 2)))
    # Peaks at the band edges: a low-pass (omega = 0) and a high-pass (omega = pi).
    systems.append(("low-pass, peak at 0", np.array([[0.8]]), np.array([[1.0]]),
                    np.array([[1.0]]), np.array([[0.0]])))
    systems.append(("high-pass, peak at pi", np.array([[-0.7]]), np.array([[1.0]]),
                    np.array([[1.0]]), np.array([[0.5]])))
    for name, a, b, c, d in systems:
        n, m, p = a.shape[0], b.shape[1], c.shape[0]
        gpeak, fpeak = slycot.ab13dd('D', 'I', 'N', 'D', n, m, p, a, np.eye(n), b, c, d,
                                     tol=1e-12)
        grid, _ = grid_peak(a, b, c, d)
        # The grid is a lower bound; it misses sharp peaks by at most its resolution's share.
        assert grid <= gpeak * (1 + 1e-9), (name, grid, gpeak)
        assert grid >= gpeak * 0.5, (name, grid, gpeak)
        cases.append({"name": name, "a": a.tolist(), "b": b.tolist(), "c": c.tolist(),
                      "d": d.tolist(), "norm": float(gpeak), "peak_rad_per_sample": float(fpeak),
                      "grid_lower_bound": float(grid)})
    print(json.dumps({"generator": "tools/gen_hinf_reference.py (slycot "
                      + slycot.__version__ + ", SLICOT AB13DD, tol 1e-12)",
                      "cases": cases}, indent=1))


if __name__ == "__main__":
    main()
