"""The attribute preparation on real segmentations, and the peaks against plain clusterings.

Three real volumes: the vendored plant cells (``tests/data/plantseg_1135_mini.npz``, 54
cells, with its image and voxel size in um), the vendored fly FIB-SEM neurons
(``tests/data/gala_fibsem_train.npz``, 87 segments, with its image) and the 512^3 dense
connectomics cutout rebuilt by ``benchmarks/realdata.py`` (2,523 segments, voxel size in nm,
no image; skipped, with the rebuild command, when it is missing). Attributes come from
``measure_segments``. For each volume and each method (pca, umap, tsne):

* **Preparation.** ``auto_transfer_function(table, method=m, seed=0)`` with the defaults
  (the preparation of ``data/prepare.py``) against the *old preparation*, every column
  z-scored with positions and duplicates kept (``transform="none", standardize="zscore",
  exclude_positions=False, duplicate_threshold=None``): number of peaks, share of the used
  segments in the largest peak, time (median of repeats, warm: numba compiled, the
  process's projection cache emptied before every call).
* **Agreement with plain clusterings** of the default run's peaks (``res.peak``), all fitted
  on the same prepared matrix the projection saw (``prepare_attributes(table)[0].X``):
  KMeans and a Gaussian mixture (full covariances) with k = the number of peaks, and
  HDBSCAN with ``min_cluster_size = max(5, n // 50)`` (``min_samples`` the same, sklearn's
  default). Figures: adjusted Rand index between the peaks and each clustering (HDBSCAN's
  noise counts as one more group there); silhouette score in the prepared attribute space
  (Euclidean) of the peaks and of each clustering, HDBSCAN's noise segments left out; and
  spatial coherence.
* **Spatial coherence** of a grouping: over the unordered pairs of distinct segments that
  touch in the label volume, the fraction whose two segments are in the same group, against the same
  fraction after randomly permuting the group labels over the segments (mean of 20
  permutations, seed 0), which keeps the group sizes; their ratio is how many times more
  often touching segments share a group than chance. Pairs with a segment outside the
  grouping (unused, or HDBSCAN noise) are left out. Two segments *touch* when they share a
  voxel face along z, y or x, or face each other across a single background voxel (the
  fly ground truth separates every pair of neighbours by a one-voxel boundary of label 0,
  so it has no face-adjacent pairs at all); the face-only count is reported beside it.

Seeds are fixed (projection seed 0, clusterings ``random_state=0``).

    python benchmarks/bench_real_attributes.py [--quick] [--repeats N] [--json PATH | --no-json]
    python benchmarks/bench_real_attributes.py --tables benchmarks/results/bench_real_attributes.json

``--quick`` leaves out the connectomics volume and times single calls (about a minute);
``--tables FILE`` prints the tables of a results file without running anything. Figures go
to ``benchmarks/results/bench_real_attributes.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings

import numpy as np

import napari_volume_puzzle as vp
from _bench import ROOT, Results, add_json_arguments, median_time
from napari_volume_puzzle.auto.projection import clear_cache
from napari_volume_puzzle.data.prepare import prepare_attributes

METHODS = ("pca", "umap", "tsne")
OLD = dict(transform="none", standardize="zscore", exclude_positions=False, duplicate_threshold=None)
PERMUTATIONS = 20
#: Background voxels two segments may have between them and still touch (gala's boundaries are one voxel).
GAP = 1


def volumes(quick: bool) -> list[tuple[str, np.ndarray, np.ndarray | None, tuple[float, ...] | None, str]]:
    """(name, labels, image, spacing, description) of each real volume available."""
    data = ROOT / "tests" / "data"
    p = np.load(data / "plantseg_1135_mini.npz")
    g = np.load(data / "gala_fibsem_train.npz")
    out = [
        ("plantseg", p["labels"], p["image"], tuple(float(s) for s in p["voxel_size_um"]), "plant cells, image, um"),
        ("gala", g["labels"], g["image"], None, "fly FIB-SEM neurons, image, voxels"),
    ]
    if quick:
        return out
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import realdata

    loaded = realdata.load()
    if loaded is None:
        print(f"connectomics skipped: {realdata.rebuild_hint()}")
    else:
        labels, voxel = loaded
        out.append(("connectomics", labels, None, tuple(voxel), "dense EM cutout 512^3, no image, nm"))
    return out


def touching_pairs(labels: np.ndarray, ids: np.ndarray, max_gap: int = GAP) -> np.ndarray:
    """Unordered pairs of segments that touch, as rows of ``ids``; shape (m, 2), int64.

    Two segments touch when a voxel of one and a voxel of the other are ``d`` voxels apart
    along z, y or x, ``1 <= d <= max_gap + 1``, with only background (0) between them:
    ``max_gap=0`` is face adjacency, ``max_gap=1`` also bridges a one-voxel boundary.
    ``ids`` sorted uint64 (the segments of the grouping); an id not in ``ids`` makes no
    pair. Vectorised: per axis and distance one comparison of the volume with itself
    shifted, then the ids of the voxels found mapped to rows.
    """
    ids = np.asarray(ids, dtype=np.uint64)
    if np.any(np.diff(ids) <= 0):
        raise ValueError("ids must be sorted and unique")
    n = len(ids)
    codes = []
    for axis in range(labels.ndim):
        size = labels.shape[axis]

        def cut(start: int, stop: int, axis: int = axis) -> np.ndarray:
            sl = [slice(None)] * labels.ndim
            sl[axis] = slice(start, stop)
            return labels[tuple(sl)]

        for d in range(1, max_gap + 2):
            if d >= size:
                break
            a, b = cut(0, size - d), cut(d, size)
            hit = (a != b) & (a != 0) & (b != 0)
            for e in range(1, d):  # only background in between
                hit &= cut(e, size - d + e) == 0
            ia, ib = _rows(ids, a[hit]), _rows(ids, b[hit])
            ok = (ia >= 0) & (ib >= 0)
            ia, ib = ia[ok], ib[ok]
            codes.append(np.unique(np.minimum(ia, ib) * n + np.maximum(ia, ib)))
    code = np.unique(np.concatenate(codes)) if codes else np.zeros(0, np.int64)
    return np.stack([code // n, code % n], axis=1)


def _rows(ids: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Row of each value in sorted ``ids``, -1 where it is not there."""
    values = values.astype(np.uint64, copy=False)
    i = np.minimum(np.searchsorted(ids, values), len(ids) - 1).astype(np.int64)
    return np.where(ids[i] == values, i, -1)


def coherence(groups: np.ndarray, pairs: np.ndarray, seed: int = 0) -> tuple[float, float, int]:
    """(fraction of touching pairs in one group, the same after permuting the groups, pairs used).

    ``groups`` (n,) int, -1 for a segment outside the grouping; ``pairs`` (m, 2) row indices.
    """
    keep = (groups[pairs[:, 0]] >= 0) & (groups[pairs[:, 1]] >= 0)
    pr = pairs[keep]
    if len(pr) == 0:
        return float("nan"), float("nan"), 0
    observed = float(np.mean(groups[pr[:, 0]] == groups[pr[:, 1]]))
    rng = np.random.default_rng(seed)
    inside = np.flatnonzero(groups >= 0)
    perm = groups.copy()
    fractions = []
    for _ in range(PERMUTATIONS):
        perm[inside] = rng.permutation(groups[inside])
        fractions.append(np.mean(perm[pr[:, 0]] == perm[pr[:, 1]]))
    return observed, float(np.mean(fractions)), len(pr)


def fresh_run(table: vp.SegmentTable, method: str, **kw) -> vp.AutoResult:
    """``auto_transfer_function(table, method=method, seed=0, **kw)`` with the projection computed.

    UMAP and t-SNE results are cached within the process (``auto/projection.py``); the
    cache is emptied first so that every timed call projects.
    """
    clear_cache()
    return vp.auto_transfer_function(table, method=method, seed=0, **kw)


def silhouette(X: np.ndarray, groups: np.ndarray) -> float | None:
    """Silhouette score of the rows with ``groups >= 0``; None when fewer than 2 groups remain."""
    from sklearn.metrics import silhouette_score

    ok = groups >= 0
    k = len(np.unique(groups[ok]))
    if k < 2 or k >= ok.sum():
        return None
    return float(silhouette_score(X[ok], groups[ok]))


def clusterings(X: np.ndarray, k: int) -> dict[str, np.ndarray]:
    """KMeans and GaussianMixture with k groups (k >= 2), on the prepared matrix."""
    from sklearn.cluster import KMeans
    from sklearn.mixture import GaussianMixture

    return {
        f"KMeans k={k}": KMeans(n_clusters=k, n_init=10, random_state=0).fit_predict(X),
        f"GMM k={k}": GaussianMixture(n_components=k, covariance_type="full", random_state=0).fit(X).predict(X),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="no connectomics volume, single timed calls")
    ap.add_argument("--repeats", type=int, default=None, help="timed calls per run (default 3; --quick 1)")
    ap.add_argument("--tables", metavar="FILE", help="print the tables of a results file and exit")
    add_json_arguments(ap)
    args = ap.parse_args()
    if args.tables:
        with open(args.tables) as fh:
            print_tables(json.load(fh)["figures"])
        return
    from sklearn.cluster import HDBSCAN
    from sklearn.metrics import adjusted_rand_score

    repeats = args.repeats or (1 if args.quick else 3)
    vols = volumes(args.quick)
    out = Results(
        "bench_real_attributes",
        {
            "quick": args.quick,
            "repeats": repeats,
            "volumes": [v[0] for v in vols],
            "methods": METHODS,
            "seed": 0,
            "old_preparation": OLD,
            "hdbscan_min_cluster_size": "max(5, n // 50)",
            "coherence_permutations": PERMUTATIONS,
        },
        extra_packages=("scikit-learn", "pandas"),
    )
    for v, (name, labels, image, spacing, what) in enumerate(vols):
        t = time.perf_counter()
        df = vp.measure_segments(labels, image=image, spacing=spacing)
        t_measure = time.perf_counter() - t
        table = vp.SegmentTable.from_dataframe(df)
        fm, prep = prepare_attributes(table)
        X, n = fm.X, fm.X.shape[0]
        rows = fm.rows
        shape = "x".join(map(str, labels.shape))
        print(f"\n== {name}: {what}, {shape}, {n} segments, measured in {t_measure:.2f} s")
        print(prep)
        logged = [d.name for d in prep.decisions if d.used and d.transform != "none"]
        excluded = prep.excluded
        out.add(
            f"{name}: measure_segments, {shape}",
            t_measure,
            volume=name,
            kind="measure",
            segments=len(df),
            note="one call",
        )
        out.add(
            f"{name}: attributes used",
            len(prep.used),
            "columns",
            baseline="old preparation",
            baseline_value=len(prep.decisions),
            volume=name,
            kind="attributes",
            transformed=logged,
            excluded=excluded,
            robust=[d.name for d in prep.decisions if d.scaling == "robust"],
        )
        pairs = touching_pairs(labels, fm.ids)
        faces = len(touching_pairs(labels, fm.ids, max_gap=0))
        print(f"{len(pairs)} touching segment pairs ({faces} of them sharing a voxel face)")
        out.add(
            f"{name}: touching segment pairs",
            len(pairs),
            "pairs",
            baseline=f"sharing a voxel face (gap 0 instead of {GAP})",
            baseline_value=faces,
            volume=name,
            kind="pairs",
        )

        mcs = max(5, n // 50)
        hdb = HDBSCAN(min_cluster_size=mcs, copy=True).fit_predict(X)
        n_hdb = len(np.unique(hdb[hdb >= 0]))
        noise = float(np.mean(hdb < 0))
        hdb_sil = silhouette(X, hdb)
        obs, perm, m = coherence(hdb, pairs)
        out.add(
            f"{name}: HDBSCAN min_cluster_size={mcs}: clusters",
            n_hdb,
            "clusters",
            volume=name,
            kind="hdbscan",
            noise_fraction=noise,
            silhouette=hdb_sil,
            coherence=obs,
            coherence_random=perm,
            coherence_ratio=obs / perm if perm else None,
            pairs=m,
            note="silhouette and coherence without the noise segments",
        )

        for method in METHODS:
            runs = {}
            for tag, kw in (("default", {}), ("old", OLD)):
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    timing = median_time(
                        lambda kw=kw: fresh_run(table, method, **kw),
                        repeats,
                        warmup=1 if v == 0 else 0,  # numba compilation / cache load, on the first volume
                    )
                res = timing.result
                counts = np.bincount(res.peak[res.used], minlength=res.n_peaks)
                runs[tag] = (timing, res, counts, sorted({str(w.message).split(":")[0] for w in caught}))
            (t_new, res, c_new, w_new), (t_old, res_old, c_old, w_old) = runs["default"], runs["old"]
            base = dict(volume=name, method=method)
            out.add(
                f"{name} {method}: number of peaks",
                res.n_peaks,
                "peaks",
                baseline="old preparation",
                baseline_value=res_old.n_peaks,
                kind="peaks",
                counts=sorted(c_new.tolist(), reverse=True),
                baseline_counts=sorted(c_old.tolist(), reverse=True),
                warnings=w_new,
                baseline_warnings=w_old,
                **base,
            )
            out.add(
                f"{name} {method}: largest peak share",
                c_new.max() / c_new.sum(),
                "fraction",
                baseline="old preparation",
                baseline_value=c_old.max() / c_old.sum(),
                kind="share",
                **base,
            )
            out.add(
                f"{name} {method}: auto_transfer_function",
                t_new,
                baseline="old preparation",
                baseline_value=t_old,
                kind="time",
                **base,
            )
            print(
                f"{method:5s} peaks {res.n_peaks} {sorted(c_new.tolist(), reverse=True)} "
                f"(old {res_old.n_peaks} {sorted(c_old.tolist(), reverse=True)}), "
                f"{t_new.wall:.2f} s (old {t_old.wall:.2f} s)",
                flush=True,
            )

            assert np.array_equal(res.segment_ids[rows], fm.ids) and res.used[rows].all()
            peaks = res.peak[rows]
            groups = {"peaks": peaks}
            k = res.n_peaks
            if k >= 2:  # one peak: nothing to compare with
                groups.update(clusterings(X, k))
                groups[f"HDBSCAN mcs={mcs}"] = hdb
            for gname, g in groups.items():
                obs, perm, m = coherence(g, pairs)
                ari = None if gname == "peaks" else float(adjusted_rand_score(peaks, g))
                sil = hdb_sil if gname.startswith("HDBSCAN") else silhouette(X, g)
                out.add(
                    f"{name} {method}: coherence of {'the peaks' if gname == 'peaks' else gname}",
                    obs,
                    "fraction of touching pairs",
                    baseline="random permutation",
                    baseline_value=perm,
                    kind="grouping",
                    grouping=gname,
                    groups=int(len(np.unique(g[g >= 0]))),
                    ari_vs_peaks=ari,
                    silhouette=sil,
                    coherence_ratio=obs / perm if perm else None,
                    pairs=m,
                    **base,
                )
    print()
    print_tables(out.document()["figures"])
    out.write(args)


def _f(x: float | None, fmt: str = ".2f") -> str:
    return "" if x is None else format(x, fmt)


def _i(x: float | None) -> str:
    return "" if x is None else str(int(x))


def print_tables(figures: list[dict]) -> None:
    """The readable tables (markdown) of a run's figures."""
    by = {}
    for f in figures:
        by.setdefault(f.get("kind"), []).append(f)
    print("Peaks, default preparation vs old (every column z-scored, positions and duplicates kept)\n")
    print(
        "| volume | segments | method | peaks | largest peak | time (s) | old: peaks | old: largest | old: time (s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    seg = {f["volume"]: f["segments"] for f in by.get("measure", [])}
    share = {(f["volume"], f["method"]): f for f in by.get("share", [])}
    times = {(f["volume"], f["method"]): f for f in by.get("time", [])}
    for f in by.get("peaks", []):
        key = (f["volume"], f["method"])
        s, t = share[key], times[key]
        print(
            f"| {f['volume']} | {seg.get(f['volume'], '')} | {f['method']} | {_i(f['value'])} | {_f(s['value'], '.0%')} | "
            f"{_f(t['value'])} | {_i(f['baseline_value'])} | {_f(s['baseline_value'], '.0%')} | {_f(t['baseline_value'])} |"
        )
    print("\nAttributes the default preparation used\n")
    print("| volume | used / measured | transformed | left out |")
    print("|---|---|---|---|")
    pairs = {f["volume"]: f for f in by.get("pairs", [])}
    for f in by.get("attributes", []):
        left = ", ".join(
            f"{k} ({'position' if 'position' in v else 'duplicate' if 'duplicate' in v else v})"
            for k, v in f["excluded"].items()
        )
        print(
            f"| {f['volume']} | {_i(f['value'])} / {_i(f['baseline_value'])} | {', '.join(f['transformed'])} | {left} |"
        )
    print("\nPeaks of the default run against clusterings of the same prepared attributes\n")
    print("| volume | method | grouping | groups | ARI vs peaks | silhouette | coherence | random | ratio |")
    print("|---|---|---|---|---|---|---|---|---|")
    for f in by.get("grouping", []):
        print(
            f"| {f['volume']} | {f['method']} | {f['grouping']} | {f['groups']} | {_f(f['ari_vs_peaks'])} | "
            f"{_f(f['silhouette'])} | {_f(f['value'], '.3f')} | {_f(f['baseline_value'], '.3f')} | "
            f"{_f(f['coherence_ratio'])} |"
        )
    print("\nTouching segment pairs (face, or across one background voxel)\n")
    print("| volume | touching pairs | of them sharing a face |")
    print("|---|---|---|")
    for f in pairs.values():
        print(f"| {f['volume']} | {_i(f['value'])} | {_i(f['baseline_value'])} |")
    hd = by.get("hdbscan", [])
    if hd:
        print("\nHDBSCAN (silhouette and coherence without its noise segments)\n")
        print("| volume | min_cluster_size | clusters | noise | silhouette | coherence | random | ratio |")
        print("|---|---|---|---|---|---|---|---|")
        for f in hd:
            mcs = f["name"].split("min_cluster_size=")[1].split(":")[0]
            print(
                f"| {f['volume']} | {mcs} | {_i(f['value'])} | {_f(f['noise_fraction'], '.0%')} | {_f(f['silhouette'])} | "
                f"{_f(f['coherence'], '.3f')} | {_f(f['coherence_random'], '.3f')} | {_f(f['coherence_ratio'])} |"
            )


if __name__ == "__main__":
    main()
