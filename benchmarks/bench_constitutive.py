"""Point updates per second of the constitutive plugins on one core.

Prints, for N = 1e3 ... 1e6 material points in a mixed shear/compression step:

* ``hypoplastic`` forward Euler through the shipped plugin (a compiled per-point kernel),
  the same with error-controlled substepping, and a plain numpy statement of the same
  equations (``constitutive.hypoplastic.rate_numpy``) -- the ratio tells what the compiled
  loop buys;
* ``dp_mu_i`` through the shipped plugin (a compiled per-point kernel) and through the numpy
  statement of the same equations (``constitutive.dp_mu_i.update_numpy``), in three cases:
  elastic loading below the cone, and isochoric simple shear from beyond the cone, which
  returns every point in every step, without (one Newton iteration) and with dilation
  (``psi = 10 deg``, several iterations). The fraction of points that returned in the last
  step is printed for both, to show which path was timed.

Target (issue "Foundation"): >= 5e6 hypoplastic forward-Euler updates/s per core at N >= 1e4,
and the shipped path no slower than half a compiled loop of the same equations (both plugins
now ship one; the numpy columns show what it buys).

Run: ``.venv/bin/python benchmarks/bench_constitutive.py [--max-n 1e6] [--seconds 1]``.
"""

from __future__ import annotations

import argparse
import os
import time

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

import constitutive  # noqa: E402
from constitutive.dp_mu_i import update_numpy  # noqa: E402
from constitutive.hypoplastic import rate_numpy  # noqa: E402


def loading(n: int, rate: float = 1e-3):
    D = np.zeros((n, 3, 3))
    D[:, 0, 0] = -rate
    D[:, 0, 1] = D[:, 1, 0] = rate
    W = np.zeros((n, 3, 3))
    W[:, 0, 1], W[:, 1, 0] = rate, -rate
    return D, W


def rate_of(step, n: int, seconds: float) -> float:
    step()  # compile / warm caches
    reps, t0 = 0, time.perf_counter()
    while True:
        step()
        reps += 1
        dt = time.perf_counter() - t0
        if dt > seconds and reps >= 3:
            return reps * n / dt


def hypoplastic_rows(sizes, seconds):
    rows = []
    for n in sizes:
        D, W = loading(n)
        out = {}
        for integ in ("euler", "adaptive"):
            model = constitutive.get("hypoplastic", "pine-as-ground", integrator=integ)
            st = model.initial_state(n, -1e3 * np.eye(3), 1.0)
            out[integ] = rate_of(lambda m=model, s=st, D=D, W=W: m.update(s, D, W, 1e-3), n,
                                 seconds)
        model = constitutive.get("hypoplastic", "pine-as-ground")
        prm = model.params
        st = model.initial_state(n, -1e3 * np.eye(3), 1.0)

        def numpy_euler(st=st, prm=prm, D=D, W=W):
            sdot, edot = rate_numpy(prm, st.stress, st.void_ratio, D, W)
            st.stress += 1e-3 * sdot
            st.void_ratio += 1e-3 * edot

        out["numpy"] = rate_of(numpy_euler, n, seconds)
        rows.append((n, out))
    return rows


#: dp_mu_i cases: (label, dilation angle psi in deg, plastic loading?)
DP_CASES = (("elastic", 0.0, False), ("plastic", 0.0, True), ("plastic, psi=10", 10.0, True))


def dp_case(n: int, psi: float, plastic: bool):
    """Model, initial stress and (D, W) of one dp_mu_i case (time step 1e-4 s)."""
    model = constitutive.get("dp_mu_i", "pine-dp-mu-i", psi=psi)
    p0 = 1e3
    stress = -p0 * np.eye(3)
    if not plastic:
        # compression with shear (the hypoplastic loading): tau grows slower than mu_s p
        return model, stress, loading(n, rate=1.0)
    # isochoric simple shear at 0.1/s from tau = mu_2 p (beyond the cone at any I): the first
    # step returns onto the cone and every later trial lies beyond it again. At 0.1/s mu(I) =
    # 0.85, so the cone binds before the tension cut-off (tau = p in plane shear); at 1/s
    # mu(I) = 1.07 and the points would sit on the cut-off instead
    stress[0, 1] = stress[1, 0] = model.params.mu_2 * p0
    D = np.zeros((n, 3, 3))
    D[:, 0, 1] = D[:, 1, 0] = 0.05
    W = np.zeros((n, 3, 3))
    W[:, 0, 1], W[:, 1, 0] = 0.05, -0.05
    return model, stress, (D, W)


def dp_rows(sizes, seconds):
    rows = []
    for label, psi, plastic in DP_CASES:
        for n in sizes:
            model, stress, (D, W) = dp_case(n, psi, plastic)
            out = {}
            for name, step in (("plugin", model.update),
                               ("numpy", lambda *a, m=model: update_numpy(m, *a))):
                st = model.initial_state(n, stress, 1.0)
                out[name] = rate_of(lambda s=st, f=step, D=D, W=W: f(s, D, W, 1e-4), n,
                                    seconds)
                out[name + "_plastic"] = float(np.mean(st.newton_iterations > 0))
            rows.append((label, n, out))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-n", type=float, default=1e6)
    ap.add_argument("--seconds", type=float, default=1.0, help="timing window per entry")
    args = ap.parse_args(argv)
    sizes = [n for n in (10**3, 10**4, 10**5, 10**6) if n <= args.max_n]

    print("hypoplastic (pine-as-ground), point updates per second on one core")
    print(f"{'N':>9} {'euler':>10} {'adaptive':>10} {'numpy':>10} {'euler/numpy':>12}")
    ok = True
    for n, r in hypoplastic_rows(sizes, args.seconds):
        print(f"{n:>9.0e} {r['euler']:>10.3g} {r['adaptive']:>10.3g} {r['numpy']:>10.3g} "
              f"{r['euler'] / r['numpy']:>12.2f}")
        if n >= 10**4:
            ok &= r["euler"] >= 5e6
    print(f"target >= 5e6 forward-Euler updates/s at N >= 1e4: {'met' if ok else 'NOT met'}")

    print("\ndp_mu_i (pine-dp-mu-i), point updates per second on one core; 'returned': fraction")
    print("of points that returned to the cone in the last step (plugin, numpy)")
    print(f"{'case':>16} {'N':>9} {'plugin':>10} {'numpy':>10} {'plugin/numpy':>13} "
          f"{'returned':>11}")
    for label, n, r in dp_rows(sizes, args.seconds):
        print(f"{label:>16} {n:>9.0e} {r['plugin']:>10.3g} {r['numpy']:>10.3g} "
              f"{r['plugin'] / r['numpy']:>13.2f} "
              f"{r['plugin_plastic']:>5.2f} {r['numpy_plastic']:>5.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
