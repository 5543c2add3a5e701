"""napari's DirectLabelColormap conversion of a 3D slice: napari's own against ours.

A plain napari Labels layer whose label ids pass napari's cyclic-colour budget (ids above
65535, as in connectomics) takes its per-segment colours through a ``DirectLabelColormap``.
napari then converts the whole 3D slice to texture values on the main thread, per voxel
through a typed dictionary, on every colour change. ``apply_segment_colors`` (the dock
widget with the custom renderer off, or any script) uses a subclass whose conversion runs
``render.mixture.LabelMap`` (numba, parallel); the values are napari's own (tests:
``tests/test_napari_colors.py``).

Figures, each the median of ``--repeats`` (the baseline, napari's, in the same run):

* ``convert``: ``colormap._data_to_texture(labels)`` of the whole volume;
* ``layer.colormap = ...``: a new colour for every segment of a Labels layer of a 3D
  ``ViewerModel`` (napari's slicing, the conversion and its events; no GL frame).

Volume: the real 512^3 connectomics cutout (``benchmarks/realdata.py``; 2,523 segments,
ids up to ~9.8e7). ``--quick``: a 256^3 synthetic volume with 2,000 ids above 65535.
Figures go to ``benchmarks/results/bench_direct_texture.json`` (``--json``, ``--no-json``).
"""

from __future__ import annotations

import argparse

import numpy as np

from _bench import Results, add_json_arguments, median_time


def _volume(quick: bool) -> tuple[np.ndarray, str]:
    if quick:
        rng = np.random.default_rng(0)
        ids = (rng.choice(10**8, 2000, replace=False) + 70_000).astype(np.uint32)
        coarse = ids[rng.integers(0, ids.size, (32, 32, 32))]
        return np.kron(coarse, np.ones((8, 8, 8), np.uint32)), "256^3 synthetic, 2000 segments"
    import realdata

    labels = realdata.require("bench_direct_texture")
    return labels, f"{'x'.join(map(str, labels.shape))} connectomics, {len(np.unique(labels)) - 1} segments"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="256^3 synthetic instead of the real 512^3")
    parser.add_argument("--repeats", type=int, default=3)
    add_json_arguments(parser)
    args = parser.parse_args(argv)

    from napari.components import ViewerModel
    from napari.utils.colormaps import DirectLabelColormap

    from napari_volume_puzzle._napari._private import direct_label_colormap

    labels, what = _volume(args.quick)
    ids = np.unique(labels)
    ids = ids[ids != 0]
    res = Results("bench_direct_texture", {"quick": args.quick, "repeats": args.repeats, "volume": what})
    print(f"== {what} ==", flush=True)
    rng = np.random.default_rng(1)
    palettes = [rng.uniform(0.1, 1.0, (ids.size, 4)) for _ in range(args.repeats + 1)]

    def colour_dict(k: int) -> dict:
        return {None: np.zeros(4), 0: np.zeros(4), **dict(zip(ids.tolist(), palettes[k]))}

    makers = {"napari": DirectLabelColormap, "ours": direct_label_colormap}
    # the conversion alone (each colormap built beforehand; first calls compile)
    for maker in makers.values():
        maker(color_dict=colour_dict(0), background_value=0)._data_to_texture(labels[:4])
    convert = {}
    for name, maker in makers.items():
        cms = [maker(color_dict=colour_dict(k), background_value=0) for k in range(args.repeats)]
        it = iter(cms)
        convert[name] = median_time(lambda it=it: next(it)._data_to_texture(labels), args.repeats)
    if not np.array_equal(convert["ours"].result, convert["napari"].result):
        raise SystemExit("bench_direct_texture: the two conversions differ")
    res.add("convert the 3D slice: napari's DirectLabelColormap", convert["napari"])
    res.add("convert the 3D slice: ours", convert["ours"], baseline="napari", baseline_value=convert["napari"])

    # a colour change on a layer of a 3D viewer model: napari's slicing and events included
    assign = {}
    for name, maker in makers.items():
        viewer = ViewerModel(ndisplay=3)
        layer = viewer.add_labels(labels)
        layer.colormap = maker(color_dict=colour_dict(args.repeats), background_value=0)
        cms = iter([maker(color_dict=colour_dict(k), background_value=0) for k in range(args.repeats)])

        def set_colormap(layer=layer, cms=cms):
            layer.colormap = next(cms)

        assign[name] = median_time(set_colormap, args.repeats)
        viewer.layers.clear()
    res.add("layer.colormap = new colours (3D ViewerModel): napari's DirectLabelColormap", assign["napari"])
    res.add(
        "layer.colormap = new colours (3D ViewerModel): ours",
        assign["ours"],
        baseline="napari",
        baseline_value=assign["napari"],
    )
    for f in res.figures:
        ratio = f" (ratio {f['ratio']:.1f})" if f.get("ratio") else ""
        print(f"{f['name']}: {f['value']:.4g} {f['unit']}{ratio}")
    res.write(args)


if __name__ == "__main__":
    main()
