"""Benchmark: geodesic sigma (RK4 streamlines) per grid node and per segment.

Input: a 2-D embedding of ``n`` "segments" drawn from a mixture of anisotropic Gaussian
clusters, its KDE on a ``G x G`` grid (``density.kde_grid``) and the Morse-Smale
manifolds (``morse.morse_smale`` when that module is present, else a discrete
steepest-slope stand-in). Prints

* the numba compile time (first call in a fresh process with an empty cache),
* the per-node field (``sigma_field``) warm time, against a naive baseline: the same
  RK4 integration vectorised in numpy (all streamlines in lock step),
* per-segment sigma at several ``n`` with ``per_sample="auto"`` against the baseline
  ``per_sample="all"`` (every sample integrated), their ratio, the fraction of samples
  integrated by ``auto`` and the largest |sigma_auto - sigma_all|.

Timings are medians of ``--repeats`` runs. Usage::

    python benchmarks/bench_geodesic.py            # G = 128, n = 1e4, 1e5, 1e6
    python benchmarks/bench_geodesic.py --quick    # G = 128, n = 1e3, 1e4

Figures go to ``benchmarks/results/bench_geodesic.json`` (``--json PATH``, ``--no-json``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from _bench import Results, add_json_arguments, median_time
from napari_volume_puzzle.auto.density import kde_grid
from napari_volume_puzzle.auto.geodesic import _auto_integrate, geodesic_sigma, sigma_field


def cluster_points(n: int, seed: int = 0) -> np.ndarray:
    """``n`` 2-D points from 7 anisotropic Gaussian clusters of unequal size."""
    rng = np.random.default_rng(seed)
    k = 7
    centres = rng.uniform(-10, 10, (k, 2))
    weights = rng.dirichlet(np.full(k, 2.0))
    which = rng.choice(k, size=n, p=weights)
    scale = rng.uniform(0.6, 2.0, (k, 2))
    angle = rng.uniform(0, np.pi, k)
    z = rng.normal(size=(n, 2)) * scale[which]
    c, s = np.cos(angle[which]), np.sin(angle[which])
    return centres[which] + np.column_stack((c * z[:, 0] - s * z[:, 1], s * z[:, 0] + c * z[:, 1]))


def steepest_labels(values: np.ndarray, spacing, ascend: bool) -> tuple[np.ndarray, np.ndarray]:
    """Stand-in Morse-Smale manifolds: steepest slope on the 8-neighbourhood, pointer jumping."""
    f = values if ascend else -values
    g0, g1 = f.shape
    dx, dy = spacing
    pad = np.pad(f, 1, constant_values=-np.inf)
    node = np.arange(f.size).reshape(f.shape)
    best = np.zeros(f.shape)
    ptr = node.copy()
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di or dj:
                nb = pad[1 + di : 1 + di + g0, 1 + dj : 1 + dj + g1]
                slope = (nb - f) / np.hypot(di * dx, dj * dy)
                better = slope > best
                best = np.where(better, slope, best)
                ptr = np.where(better, node + di * g1 + dj, ptr)
    ptr = ptr.ravel()
    while True:
        nxt = ptr[ptr]
        if np.array_equal(nxt, ptr):
            break
        ptr = nxt
    roots, lab = np.unique(ptr, return_inverse=True)
    return np.stack([roots // g1, roots % g1], 1).astype(np.int64), lab.reshape(f.shape)


def manifolds(values: np.ndarray, spacing) -> tuple[np.ndarray, ...]:
    try:
        from napari_volume_puzzle.auto.morse import morse_smale
    except ImportError:
        morse_smale = None
    if morse_smale is not None:
        try:
            msc = morse_smale(values)
            return msc.maxima, msc.minima, msc.ascending, msc.descending, "morse.morse_smale"
        except TypeError:
            pass
    mx, asc = steepest_labels(values, spacing, True)
    mn, desc = steepest_labels(values, spacing, False)
    return mx, mn, asc, desc, "steepest-slope stand-in"


def naive_field(values, maxima, minima, asc, desc, spacing, step=0.5):
    """Baseline: unit-speed RK4 from every node, all streamlines in lock step in numpy."""
    g0, g1 = values.shape
    dx, dy = spacing
    fi, fj = np.gradient(values)
    vi, vj = fi / dx**2, fj / dy**2
    gmax2 = np.max((fi / dx) ** 2 + (fj / dy) ** 2)
    max_steps = int(np.ceil(2 * (g0 + g1) / step))

    def bil(a, q):
        i0 = np.minimum(q[:, 0].astype(np.int64), g0 - 2)
        j0 = np.minimum(q[:, 1].astype(np.int64), g1 - 2)
        ti, tj = q[:, 0] - i0, q[:, 1] - j0
        return (
            a[i0, j0] * (1 - ti) * (1 - tj)
            + a[i0 + 1, j0] * ti * (1 - tj)
            + a[i0, j0 + 1] * (1 - ti) * tj
            + a[i0 + 1, j0 + 1] * ti * tj
        )

    def direction(q, sgn):
        q = np.column_stack((np.clip(q[:, 0], 0, g0 - 1), np.clip(q[:, 1], 0, g1 - 1)))
        v = sgn * np.column_stack((bil(vi, q), bil(vj, q)))
        v[(q[:, 0] <= 0) & (v[:, 0] < 0), 0] = 0
        v[(q[:, 0] >= g0 - 1) & (v[:, 0] > 0), 0] = 0
        v[(q[:, 1] <= 0) & (v[:, 1] < 0), 1] = 0
        v[(q[:, 1] >= g1 - 1) & (v[:, 1] > 0), 1] = 0
        m2 = (v[:, 0] * dx) ** 2 + (v[:, 1] * dy) ** 2
        ok = m2 > 1e-20 * gmax2
        norm = np.where(ok, np.hypot(v[:, 0], v[:, 1]), 1.0)
        return v / norm[:, None] * ok[:, None], ok

    def on_border(p):
        return (p[:, 0] == 0) | (p[:, 0] == g0 - 1) | (p[:, 1] == 0) | (p[:, 1] == g1 - 1)

    nodes = np.argwhere(np.ones((g0, g1), bool)).astype(float)
    dist = []
    for sgn, labels, targets in ((1.0, asc, maxima), (-1.0, desc, minima)):
        q = nodes.copy()
        s = np.zeros(len(q))
        active = np.ones(len(q), bool)
        outside = np.zeros(len(q), bool)
        fcur = bil(values, q)
        for _ in range(max_steps):
            a = np.flatnonzero(active)
            if a.size == 0:
                break
            qa = q[a]
            t = targets[labels[np.floor(qa[:, 0] + 0.5).astype(int), np.floor(qa[:, 1] + 0.5).astype(int)]]
            far = np.sum((qa - t) ** 2, axis=1) > 1.0
            if sgn < 0:  # a boundary minimum stands for the outside: stop at the border
                out = on_border(qa) & on_border(t)
                outside[a[out]] = True
                far &= ~out
            k1, ok = direction(qa, sgn)
            go = far & ok
            k2, _ = direction(qa + 0.5 * step * k1, sgn)
            k3, _ = direction(qa + 0.5 * step * k2, sgn)
            k4, _ = direction(qa + step * k3, sgn)
            qn = qa + step / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            qn[:, 0] = np.clip(qn[:, 0], 0, g0 - 1)
            qn[:, 1] = np.clip(qn[:, 1], 0, g1 - 1)
            fn = bil(values, qn)
            go &= sgn * (fn - fcur[a]) > 0
            acc = a[go]
            s[acc] += np.hypot((qn[go, 0] - qa[go, 0]) * dx, (qn[go, 1] - qa[go, 1]) * dy)
            q[acc] = qn[go]
            fcur[acc] = fn[go]
            active[a[~go]] = False
        lab = labels[np.floor(q[:, 0] + 0.5).astype(int), np.floor(q[:, 1] + 0.5).astype(int)]
        rest = np.hypot((q[:, 0] - targets[lab, 0]) * dx, (q[:, 1] - targets[lab, 1]) * dy)
        if sgn < 0:
            to_border = np.minimum(
                np.minimum(q[:, 0], g0 - 1 - q[:, 0]) * dx, np.minimum(q[:, 1], g1 - 1 - q[:, 1]) * dy
            )
            rest = np.where(on_border(targets[lab]), to_border, rest)
        s += np.where(outside, 0.0, rest)
        dist.append(s)
    d_p, d_v = dist
    return (d_v / np.maximum(d_p + d_v, 1e-300)).reshape(g0, g1)


COLD = """
import time
t0 = time.perf_counter()
import numpy as np
from napari_volume_puzzle.auto.geodesic import geodesic_sigma, sigma_field
v = np.exp(-((np.arange(16)[:, None] - 8.0) ** 2 + (np.arange(16)[None] - 7.0) ** 2) / 20)
asc = np.zeros((16, 16), np.int32); desc = np.zeros((16, 16), np.int32)
mx = np.array([[8, 7]]); mn = np.array([[0, 15]])
t1 = time.perf_counter()
sigma_field(v, mx, mn, asc, desc)
geodesic_sigma(np.array([[3.2, 4.1]]), v, mx, mn, asc, desc, per_sample="all")
t2 = time.perf_counter()
print(f"{t1 - t0:.3f} {t2 - t1:.3f}")
"""


def cold_compile_seconds() -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        out = subprocess.run(
            [sys.executable, "-c", COLD], env=env, capture_output=True, text=True, check=True
        ).stdout.split()
    return float(out[0]), float(out[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small fast run (n = 1e3, 1e4)")
    ap.add_argument("--grid", type=int, default=128, help="grid nodes per axis (default 128)")
    ap.add_argument("--repeats", type=int, default=None, help="repeats per timing (median)")
    add_json_arguments(ap)
    args = ap.parse_args()
    sizes = [1_000, 10_000] if args.quick else [10_000, 100_000, 1_000_000]
    repeats = args.repeats or (3 if args.quick else 5)
    res = Results("bench_geodesic", {"quick": args.quick, "grid": args.grid, "sizes": sizes, "repeats": repeats})

    import numba

    print(f"grid {args.grid}^2, numba threads {numba.get_num_threads()}, repeats {repeats}")
    imp, comp = cold_compile_seconds()
    res.add("cold start: import", imp, note="fresh process, empty numba cache")
    res.add("cold start: first calls (compile)", comp, note="fresh process, empty numba cache")
    print(f"cold start (empty numba cache): import {imp:.2f} s, first calls (compile) {comp:.2f} s")

    pts = cluster_points(max(sizes), seed=0)
    dens = kde_grid(pts[:10_000], grid_size=args.grid, bandwidth="botev")
    values, spacing = dens.values, dens.spacing
    mx, mn, asc, desc, source = manifolds(values, spacing)
    print(
        f"KDE of the first 1e4 points, bandwidth {np.round(dens.bandwidth, 3)}; {len(mx)} peaks, "
        f"{len(mn)} valleys ({source})"
    )
    coords = dens.to_grid(pts)

    t0 = time.perf_counter()
    sigma_field(values, mx, mn, asc, desc, spacing=spacing)
    t_load = time.perf_counter() - t0
    res.add("sigma_field first call (cache load)", t_load)
    print(f"sigma_field first call in this process (cache load): {t_load:.3f} s")
    field = median_time(lambda: sigma_field(values, mx, mn, asc, desc, spacing=spacing), repeats)
    base = median_time(lambda: naive_field(values, mx, mn, asc, desc, spacing), 1)
    t_field, c_field, fld = field.wall, field.cpu, field.result
    t_naive, c_naive, naive = base.wall, base.cpu, base.result
    dn = np.abs(fld.sigma - naive)
    res.add(
        f"sigma_field {args.grid}^2 (warm)",
        field,
        baseline="naive numpy lock-step RK4",
        baseline_value=base,
        median_abs_diff=float(np.median(dn)),
        p99_abs_diff=float(np.quantile(dn, 0.99)),
        manifolds=source,
    )
    print(
        f"per-node field {args.grid}^2: {t_field * 1e3:.1f} ms (cpu {c_field * 1e3:.1f} ms)   "
        f"naive numpy lock-step RK4 baseline {t_naive * 1e3:.1f} ms (cpu {c_naive * 1e3:.1f} ms)"
        f"   speed-up x{t_naive / t_field:.1f}"
    )
    print(
        f"  |sigma - naive|: median {np.median(dn):.4f}, p99 {np.quantile(dn, 0.99):.4f} "
        "(the baseline has no step control)"
    )

    print("per-segment sigma, auto vs baseline all (every sample integrated); ms wall (cpu)")
    print(
        f"{'n':>9} {'auto ms':>17} {'all ms':>17} {'all/auto':>9} {'traced %':>9} {'max|diff|':>10} {'p99|diff|':>10}"
    )
    g0, g1 = values.shape
    for n in sizes:
        c = coords[:n]
        ta = median_time(lambda: geodesic_sigma(c, values, mx, mn, asc, desc, spacing=spacing), repeats)
        tl = median_time(
            lambda: geodesic_sigma(c, values, mx, mn, asc, desc, spacing=spacing, per_sample="all"),
            repeats if n <= 100_000 else 1,
        )
        t_auto, c_auto, auto = ta.wall, ta.cpu, ta.result
        t_all, c_all, ref = tl.wall, tl.cpu, tl.result
        # samples auto integrates itself (when it interpolates at all: n > nodes needed)
        cc = np.column_stack((np.clip(c[:, 0], 0, g0 - 1), np.clip(c[:, 1], 0, g1 - 1)))
        i0 = np.minimum(cc[:, 0].astype(np.int64), g0 - 2)
        j0 = np.minimum(cc[:, 1].astype(np.int64), g1 - 2)
        c00 = i0 * g1 + j0
        corners = (c00, c00 + g1, c00 + 1, c00 + g1 + 1)
        need = np.unique(np.concatenate(corners)).size
        integrate = _auto_integrate(
            corners, fld.peak.ravel(), fld.valley.ravel(), fld.d_peak.ravel(), fld.d_valley.ravel(), 0.1
        )
        traced = 100.0 if need >= n else 100 * integrate.mean()
        diff = np.abs(auto.sigma - ref.sigma)
        res.add(
            f"geodesic_sigma per_sample=auto, n={n}",
            ta,
            baseline='per_sample="all"',
            baseline_value=tl,
            traced_percent=traced,
            max_abs_diff=float(diff.max()),
            p99_abs_diff=float(np.quantile(diff, 0.99)),
            nodes_traced=need,
        )
        print(
            f"{n:>9} {t_auto * 1e3:>8.1f} ({c_auto * 1e3:>6.1f}) {t_all * 1e3:>8.1f} "
            f"({c_all * 1e3:>6.1f}) {t_all / t_auto:>9.1f} {traced:>9.2f} {diff.max():>10.4f} "
            f"{np.quantile(diff, 0.99):>10.4f}   nodes traced {need}"
        )
    res.write(args)


if __name__ == "__main__":
    main()
