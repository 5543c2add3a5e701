"""Benchmark of napari_volume_puzzle.auto.projection against the libraries it replaces.

Measures, each method in fresh Python processes (so first-call figures include imports and
numba cache loading, as a user sees them):

* PCA of 1e6 x 10 (``--quick``: 1e5): ours vs scikit-learn's PCA, same process, medians.
* UMAP at 1e4 x 10 (``--quick``: 2000): our lean UMAP vs umap-learn defaults with a seed;
  first call in a fresh process, repeats, cold numba compilation (empty cache dir);
  trustworthiness (k=10) on a fixed 2000-point subsample and 5-NN accuracy of known cluster
  labels in 2D.
* t-SNE at 1e4 (``--quick``: 2000): ours vs scikit-learn TSNE defaults and openTSNE
  (2 threads).
* Subsample cost: full fit vs fit on a subsample + placement, trustworthiness on 2K points.

Two data sets: ``blobs`` (8 Gaussian clusters in 10D) and ``roll`` (a noisy swiss roll
linearly embedded in 10D), both z-scored. Run ``python benchmarks/bench_projection.py
[--quick] [--skip-baselines] [--repeats R]``; figures go to stdout and to
``benchmarks/results/bench_projection.json`` (``--json PATH``, ``--no-json``).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _bench import Results, add_json_arguments, median_time

HERE = str(Path(__file__).resolve().parent)

#: the module each baseline imports (a baseline whose module is missing is skipped)
BASELINE_MODULES = {"umap-learn": "umap", "sklearn-tsne": "sklearn.manifold", "opentsne": "openTSNE"}


def make_data(name: str, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray | None]:
    from sklearn.datasets import make_blobs, make_swiss_roll

    if name == "blobs":
        X, y = make_blobs(n, 10, centers=8, cluster_std=2.0, random_state=seed)
    elif name == "roll":
        S, _ = make_swiss_roll(n, noise=0.3, random_state=seed)
        rng = np.random.default_rng(seed)
        X = S @ rng.standard_normal((3, 10)) + 0.1 * rng.standard_normal((n, 10))
        y = None
    else:
        raise ValueError(name)
    return (X - X.mean(0)) / X.std(0), y


def quality(X: np.ndarray, Y: np.ndarray, y: np.ndarray | None) -> dict[str, float]:
    from sklearn.manifold import trustworthiness
    from sklearn.model_selection import cross_val_score
    from sklearn.neighbors import KNeighborsClassifier

    idx = np.random.default_rng(1).choice(len(X), min(len(X), 2000), replace=False)
    out = {"trust10": float(trustworthiness(X[idx], Y[idx], n_neighbors=10))}
    if y is not None:
        out["knn_acc"] = float(cross_val_score(KNeighborsClassifier(5), Y[idx], y[idx], cv=5).mean())
    return out


_WORKER = r"""
import json, sys, time
t0 = time.perf_counter()
kind, xpath, ypath, repeats, extra = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), json.loads(sys.argv[5])
sys.path.insert(0, sys.argv[6])
from _bench import median_time
import numpy as np
X = np.load(xpath)
res = {}


def timed(prefix, fn, reps=1):
    t = median_time(fn, reps)
    res[prefix + "_s"], res[prefix + "_cpu_s"] = t.wall, t.cpu
    return t


def repeated(fn):
    t = median_time(fn, repeats) if repeats else None
    res["repeats_s"] = list(t.walls) if t else []
    res["repeats_cpu_s"] = list(t.cpus) if t else []


if kind.startswith("ours-"):
    method = kind[5:]

    def first():
        from napari_volume_puzzle.auto.projection import project  # heavy imports happen in project()

        return project(X, method, cache=False, **extra)

    Y = timed("first_call", first).result
    from napari_volume_puzzle.auto.projection import project

    repeated(lambda: project(X, method, cache=False, **extra))
elif kind == "umap-learn":
    timed("import", lambda: __import__("umap"))
    import umap

    Y = timed("first_call", lambda: umap.UMAP(random_state=0).fit_transform(X)).result
    repeated(lambda: umap.UMAP(random_state=0).fit_transform(X))
elif kind == "sklearn-tsne":
    timed("import", lambda: __import__("sklearn.manifold"))
    from sklearn.manifold import TSNE

    Y = timed("first_call", lambda: TSNE(random_state=0).fit_transform(X)).result
elif kind == "opentsne":
    timed("import", lambda: __import__("openTSNE"))
    from openTSNE import TSNE

    Y = timed("first_call", lambda: np.asarray(TSNE(n_jobs=2, random_state=0).fit(X))).result
res["process_total_s"] = time.perf_counter() - t0
res["process_cpu_s"] = time.process_time()
np.save(ypath, np.asarray(Y, dtype=np.float64))
print("RESULT " + json.dumps(res))
"""


def fresh(
    kind: str, X: np.ndarray, tmp: Path, repeats: int = 0, extra: dict | None = None, env: dict | None = None
) -> tuple[dict, np.ndarray]:
    """Run one projection in a fresh interpreter; returns (timings, embedding)."""
    xpath, ypath = tmp / "X.npy", tmp / "Y.npy"
    np.save(xpath, X)
    cmd = [sys.executable, "-c", _WORKER, kind, str(xpath), str(ypath), str(repeats), json.dumps(extra or {}), HERE]
    t = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t
    if out.returncode != 0:
        raise RuntimeError(f"{kind} failed:\n{out.stderr[-3000:]}")
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    res = json.loads(line[7:])
    res["wall_s"] = wall
    return res, np.load(ypath)


def fmt(res: dict) -> str:
    """Wall seconds with process CPU seconds in brackets (CPU is what a shared machine's
    load does not inflate; for threaded code it exceeds wall time)."""
    parts = []
    if "import_s" in res:
        parts.append(f"import {res['import_s']:.2f} s [cpu {res['import_cpu_s']:.2f}]")
    parts.append(f"first call {res['first_call_s']:.2f} s [cpu {res['first_call_cpu_s']:.2f}]")
    if res.get("repeats_s"):
        parts.append(
            f"repeat median {statistics.median(res['repeats_s']):.2f} s "
            f"[cpu {statistics.median(res['repeats_cpu_s']):.2f}]"
        )
    parts.append(f"whole fresh process {res['wall_s']:.2f} s [cpu {res['process_cpu_s']:.2f}]")
    return ", ".join(parts)


def fmtq(q: dict) -> str:
    return ", ".join(f"{k} {v:.4f}" for k, v in q.items())


def bench_pca(n: int, repeats: int, out: Results) -> None:
    from sklearn.decomposition import PCA

    from napari_volume_puzzle.auto.projection import project

    X = np.random.default_rng(0).standard_normal((n, 10)) @ np.random.default_rng(1).standard_normal((10, 10))
    ours = median_time(lambda: project(X, "pca", cache=False), repeats)
    ref = median_time(lambda: PCA(2).fit_transform(X), repeats)
    Y, R = ours.result, ref.result
    agree = max(abs(abs(np.corrcoef(Y[:, c], R[:, c])[0, 1]) - 1) for c in range(2))
    mo, mr = ours.wall, ref.wall
    out.add(f"PCA {n} x 10", ours, baseline="sklearn PCA", baseline_value=ref, max_one_minus_abs_corr=agree)
    print(
        f"PCA {n} x 10: ours {mo:.3f} s, sklearn PCA {mr:.3f} s, ratio sklearn/ours {mr / mo:.2f}"
        f" (max |1-|corr|| {agree:.1e})"
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small n, fewer repeats")
    ap.add_argument("--skip-baselines", action="store_true", help="skip umap-learn / sklearn / openTSNE")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--only", default="pca,umap,tsne,subsample", help="comma-separated sections")
    add_json_arguments(ap)
    args = ap.parse_args(argv)
    quick = args.quick
    repeats = args.repeats or (2 if quick else 3)
    n = 2000 if quick else 10_000
    only = set(args.only.split(","))
    print(f"bench_projection: n={n}, repeats={repeats}, cpu_count={os.cpu_count()}, load avg {os.getloadavg()[0]:.1f}")
    out = Results(
        "bench_projection",
        {"quick": quick, "n": n, "repeats": repeats, "sections": sorted(only), "skip_baselines": args.skip_baselines},
        extra_packages=("scikit-learn", "umap-learn", "openTSNE"),
    )

    if "pca" in only:
        bench_pca(100_000 if quick else 1_000_000, repeats, out)

    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        for method, baselines in (("umap", ["umap-learn"]), ("tsne", ["sklearn-tsne", "opentsne"])):
            if method not in only:
                continue
            for ds in ("blobs", "roll"):
                X, y = make_data(ds, n)
                # cold numba compilation: empty cache directory
                env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / f"numba-{method}-{ds}"))
                cold, _ = fresh("ours-" + method, X, tmp, 0, env=env)
                res, Y = fresh("ours-" + method, X, tmp, repeats)
                q = quality(X, Y, y)
                ours_rep = statistics.median(res["repeats_s"]) if res["repeats_s"] else None
                tag = f"{method} {ds} {n}x10"
                out.add(f"{tag} ours: first call (fresh process)", res["first_call_s"], cpu=res["first_call_cpu_s"])
                if ours_rep is not None:
                    out.add(
                        f"{tag} ours: repeat median",
                        ours_rep,
                        cpu=statistics.median(res["repeats_cpu_s"]),
                        repeats=len(res["repeats_s"]),
                    )
                out.add(f"{tag} ours: cold-compile first call", cold["first_call_s"], cpu=cold["first_call_cpu_s"])
                for k, v in q.items():
                    out.add(f"{tag} ours: {k}", v, k)
                print(
                    f"{method} {ds} {n}x10 ours: {fmt(res)}; cold-compile first call "
                    f"{cold['first_call_s']:.2f} s [cpu {cold['first_call_cpu_s']:.2f}]; {fmtq(q)}"
                )
                if args.skip_baselines:
                    continue
                for base in baselines:
                    if importlib.util.find_spec(BASELINE_MODULES[base]) is None:
                        print(f"{method} {ds} {n}x10 {base}: not installed, skipped")
                        missing = out.params.setdefault("baselines_not_installed", [])
                        if base not in missing:
                            missing.append(base)
                        continue
                    bres, BY = fresh(base, X, tmp, 1 if base == "umap-learn" else 0)
                    bq = quality(X, BY, y)
                    # ours' first call includes its lazy imports: compare with import + first fit
                    bw = bres["import_s"] + bres["first_call_s"]
                    bc = bres["import_cpu_s"] + bres["first_call_cpu_s"]
                    ratio = bw / res["first_call_s"]
                    cratio = bc / res["first_call_cpu_s"]
                    out.add(
                        f"{tag} ours: first call (fresh process, incl. imports)",
                        res["first_call_s"],
                        cpu=res["first_call_cpu_s"],
                        baseline=f"{base} import + first call",
                        baseline_value=bw,
                        baseline_cpu=bc,
                    )
                    for k, v in q.items():
                        out.add(f"{tag} ours: {k} vs {base}", v, k, baseline=base, baseline_value=bq[k])
                    print(
                        f"{method} {ds} {n}x10 {base}: {fmt(bres)}; {fmtq(bq)}; "
                        f"(import + first call) ratio {base}/ours wall {ratio:.1f} cpu {cratio:.1f}"
                    )

        if "subsample" in only:
            ns, sub = (6000, 2000) if quick else (50_000, 10_000)
            for method in ("umap", "tsne"):
                for ds in ("blobs", "roll"):
                    X, y = make_data(ds, ns, seed=1)
                    full, Yf = fresh("ours-" + method, X, tmp, 0, extra={"subsample": ns})
                    part, Yp = fresh("ours-" + method, X, tmp, 0, extra={"subsample": sub})
                    qf, qp = quality(X, Yf, y), quality(X, Yp, y)
                    tag = f"subsample {method} {ds} n={ns}"
                    out.add(
                        f"{tag}: fit {sub} + place",
                        part["first_call_s"],
                        cpu=part["first_call_cpu_s"],
                        baseline="full fit",
                        baseline_value=full["first_call_s"],
                        baseline_cpu=full["first_call_cpu_s"],
                    )
                    for k in qf:
                        out.add(f"{tag}: {k}, fit {sub} + place", qp[k], k, baseline="full fit", baseline_value=qf[k])
                    print(
                        f"subsample {method} {ds} n={ns}: full fit {full['first_call_s']:.2f} s "
                        f"[cpu {full['first_call_cpu_s']:.2f}] ({fmtq(qf)}); fit {sub} + place "
                        f"{part['first_call_s']:.2f} s [cpu {part['first_call_cpu_s']:.2f}] ({fmtq(qp)})"
                    )
    out.write(args)


if __name__ == "__main__":
    main()
