"""The pattern finder (``find_patterns``): does it find the hidden word, and how fast.

**Validation.** Sphere puzzles of 16^3 = 4096 spheres (128^3 voxels) whose 8 attributes are
the 3 that hide the word "VP" (jointly only), 3 of noise and 2 decoys (``decoys=2``: both
split the spheres into the same two random halves, 8 standard deviations apart; clusters
far stronger than the word's, with no spatial pattern). Over ``--seeds`` puzzle seeds:

* how often ``find_patterns(table, labels=labels)`` (PCA) ranks first exactly the 3
  informative attributes, and how often its first subset reaches the word: best-peak
  F1 >= 0.9 against the truth;
* the same with ``method="umap"`` for the short list (screening is always PCA);
* against the transfer function of all attributes, with PCA and with UMAP (how often its
  best peak reaches F1 >= 0.9), and of the informative attributes (the oracle).

**Speed.** Screening every subset of at least 2 of the 8 attributes (247 subsets) at 4096
segments: ``find_patterns(top=1)``, median of ``--repeats``, against the naive search, the
full pipeline (``auto_transfer_function``, PCA, 128-node grid, geodesic interpolation) and
the coherence score on each subset, in the same run (once). The issue's bound is 60 s.

**Real data.** The 512^3 connectomics cutout (``benchmarks/realdata.py``; 2,523 segments,
anisotropic voxels): attributes from ``measure_segments`` with the voxel size, then
``find_patterns`` over face adjacency. Time, the graph, the best subsets and their scores.
Skipped, with the rebuild command, when the volume is missing.

    python benchmarks/bench_patterns.py [--quick] [--seeds N] [--repeats N] [--json PATH | --no-json]

``--quick``: 4 seeds, UMAP and real data left out. Figures go to
``benchmarks/results/bench_patterns.json``.
"""

from __future__ import annotations

import argparse
import itertools
import time
import warnings

import numpy as np

import napari_volume_puzzle as vp
from _bench import Results, add_json_arguments, median_time
from napari_volume_puzzle.auto.patterns import neighbour_graph, spatial_coherence
from napari_volume_puzzle.data.synthetic import best_peak_f1

GRID, SHAPE, N_ATTRIBUTES, DECOYS = 16, 128, 6, 2


def puzzle(seed: int) -> vp.Puzzle:
    return vp.make_sphere_puzzle(grid=GRID, shape=SHAPE, n_attributes=N_ATTRIBUTES, decoys=DECOYS, seed=seed)


def f1_of(result, pz) -> float:
    return best_peak_f1(result.peak, pz.truth_for(result.segment_ids))[0]


def validation(res: Results, seeds: int, with_umap: bool) -> None:
    rows = []
    print(f"validation: {seeds} sphere puzzles, {GRID**3} spheres, 8 attributes (3 informative, 3 noise, 2 decoys)")
    print(
        f"{'seed':>4} {'finder first':<40} {'F1':>5} {'umap F1':>8} {'all pca':>8} {'all umap':>9} {'oracle':>7} {'s':>6}"
    )
    for seed in range(seeds):
        pz = puzzle(seed)
        informative = sorted(pz.meta["informative_attributes"])
        t = time.perf_counter()
        found = vp.find_patterns(pz.features, labels=pz.labels, top=5, seed=0)
        dt = time.perf_counter() - t
        first = found[0]
        row = {
            "seed": seed,
            "first": list(first.attributes),
            "first_is_informative": sorted(first.attributes) == informative,
            "first_f1": f1_of(first.result, pz),
            "time_s": dt,
            "all_pca_f1": f1_of(vp.auto_transfer_function(pz.features, method="pca", seed=0), pz),
            "oracle_pca_f1": f1_of(vp.auto_transfer_function(pz.features, informative, method="pca", seed=0), pz),
        }
        if with_umap:
            found_u = vp.find_patterns(pz.features, labels=pz.labels, method="umap", top=3, seed=0)
            row["umap_first_f1"] = f1_of(found_u[0].result, pz)
            row["umap_first_is_informative"] = sorted(found_u[0].attributes) == informative
            row["all_umap_f1"] = f1_of(vp.auto_transfer_function(pz.features, method="umap", seed=0), pz)
        rows.append(row)
        print(
            f"{seed:>4} {','.join(first.attributes):<40} {row['first_f1']:>5.2f} {row.get('umap_first_f1', np.nan):>8.2f} "
            f"{row['all_pca_f1']:>8.2f} {row.get('all_umap_f1', np.nan):>9.2f} {row['oracle_pca_f1']:>7.2f} {dt:>6.1f}",
            flush=True,
        )

    def share(key: str, test=lambda v: v) -> float:
        vals = [test(r[key]) for r in rows if key in r]
        return float(np.mean(vals)) if vals else float("nan")

    good = lambda v: v >= 0.9  # noqa: E731
    figures = {
        "finder (pca): first subset is the informative one": share("first_is_informative"),
        "finder (pca): first subset reaches F1 >= 0.9": share("first_f1", good),
        "finder (umap short list): first subset is the informative one": share("umap_first_is_informative"),
        "finder (umap short list): first subset reaches F1 >= 0.9": share("umap_first_f1", good),
        "all attributes, pca: F1 >= 0.9": share("all_pca_f1", good),
        "all attributes, umap: F1 >= 0.9": share("all_umap_f1", good),
        "informative attributes, pca (oracle): F1 >= 0.9": share("oracle_pca_f1", good),
    }
    for name, value in figures.items():
        if not np.isnan(value):
            res.add(name, value, "share of seeds", seeds=seeds)
            print(f"  {name}: {value:.2f}")
    res.add("finder (pca), 4096 segments: time per puzzle", float(np.median([r["time_s"] for r in rows])), seeds=seeds)
    res.params["validation_rows"] = rows


def speed(res: Results, repeats: int) -> None:
    pz = puzzle(0)
    table = pz.features
    names = [c for c in table.columns if c != "label"]
    subsets = [list(c) for r in range(2, len(names) + 1) for c in itertools.combinations(names, r)]
    t_find = median_time(lambda: vp.find_patterns(table, labels=pz.labels, top=1, seed=0), repeats)
    graph = neighbour_graph(labels=pz.labels, segment_ids=np.sort(table["label"].to_numpy()))

    def naive() -> None:
        for s in subsets:
            r = vp.auto_transfer_function(table, s, method="pca", seed=0)
            spatial_coherence(r.peak, graph, seed=0)

    t_naive = median_time(naive, 1)
    ratio = res.add(
        f"screen all {len(subsets)} subsets of 8 attributes, 4096 segments (find_patterns, top=1)",
        t_find,
        baseline="full pipeline + coherence on every subset",
        baseline_value=t_naive,
    )
    print(
        f"speed: all {len(subsets)} subsets at 4096 segments: find_patterns {t_find.wall:.2f} s (median of {repeats}), "
        f"naive full pipeline per subset {t_naive.wall:.1f} s: {ratio:.1f}x; bound 60 s"
    )


def real(res: Results) -> None:
    import realdata

    loaded = realdata.load()
    if loaded is None:
        print(f"real data: skipped, {realdata.path()} is missing; rebuild with: python benchmarks/realdata.py")
        return
    labels, voxel = loaded
    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        table = vp.measure_segments(labels, spacing=voxel)
    t_measure = time.perf_counter() - t
    t = time.perf_counter()
    ids = np.sort(table["label"].to_numpy()).astype(np.uint64)
    graph = neighbour_graph(labels=labels, segment_ids=ids)
    t_graph = time.perf_counter() - t
    t = time.perf_counter()
    found = vp.find_patterns(table, graph=graph, top=5, seed=0)
    t_find = time.perf_counter() - t
    n_attr = len(found[0].result.preparation.used) if found and found[0].result.preparation else 0
    print(
        f"real 512^3 connectomics: measure {t_measure:.1f} s, {graph.kind} graph {graph.n_edges} edges "
        f"in {t_graph:.1f} s, find_patterns {t_find:.1f} s"
    )
    res.add("real 512^3: neighbour graph (faces)", t_graph, edges=graph.n_edges, kind=graph.kind)
    res.add("real 512^3: find_patterns (pca, top 5)", t_find, measured_attributes=n_attr)
    for i, p in enumerate(found):
        print(
            f"  {i + 1}. z = {p.score:6.1f}  excess {p.coherence.excess:.3f}  peaks {p.result.n_peaks}  {', '.join(p.attributes)}"
        )
    res.params["real_top"] = [
        {"attributes": list(p.attributes), "z": p.score, "excess": p.coherence.excess, "peaks": p.result.n_peaks}
        for p in found
    ]
    if found:  # what the best pattern's peaks are: segments cut by the border, sizes
        best = found[0].result
        faces = [labels[0], labels[-1], labels[:, 0], labels[:, -1], labels[:, :, 0], labels[:, :, -1]]
        cut = np.isin(best.segment_ids, np.unique(np.concatenate([f.ravel() for f in faces])))
        size = table.set_index("label").loc[best.segment_ids.astype(table["label"].dtype), "voxel_count"].to_numpy()
        peaks = []
        for k in range(best.n_peaks):
            m = best.peak == k
            peaks.append(
                {
                    "peak": k,
                    "segments": int(m.sum()),
                    "cut_by_border": float(cut[m].mean()),
                    "median_voxels": float(np.median(size[m])),
                }
            )
            print(
                f"  best pattern, peak {k}: {m.sum()} segments, {100 * cut[m].mean():.0f} % cut by the border, "
                f"median {np.median(size[m]):.0f} voxels"
            )
        res.params["real_best_peaks"] = peaks
    every = vp.auto_transfer_function(table, method="pca", seed=0)
    z_all = spatial_coherence(every.peak, graph, seed=0)
    print(f"  all attributes: z = {z_all.z:.1f}, excess {z_all.excess:.3f}, peaks {every.n_peaks}")
    res.add(
        "real 512^3: coherence z of all attributes (pca)", z_all.z, "z", best_found=found[0].score if found else None
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 seeds; UMAP and real data left out")
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=3)
    add_json_arguments(ap)
    args = ap.parse_args()
    seeds = args.seeds or (4 if args.quick else 20)
    res = Results("bench_patterns", {"quick": args.quick, "seeds": seeds, "repeats": args.repeats})
    vp.find_patterns(puzzle(99).features, labels=puzzle(99).labels, top=1)  # compile or load the kernels
    speed(res, args.repeats)
    validation(res, seeds, with_umap=not args.quick)
    if not args.quick:
        real(res)
    res.write(args)


if __name__ == "__main__":
    main()
