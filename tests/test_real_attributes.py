"""The automatic transfer function on attributes measured from real segmentations.

The two vendored volumes (``tests/data``: 54 plant cells with their image and voxel size,
87 fly neurons with their image) are measured with ``measure_segments`` and run through
``auto_transfer_function`` with its defaults, attribute preparation included. The figures
on these and on the 512^3 connectomics cutout are ``benchmarks/bench_real_attributes.py``
(``docs/attributes.md``).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

import napari_volume_puzzle as vp
from napari_volume_puzzle.data.prepare import prepare_attributes

DATA = Path(__file__).resolve().parent / "data"  # vendored real volumes (see data/README.md)
VOLUMES = ("plantseg", "gala")
FILES = {"plantseg": "plantseg_1135_mini.npz", "gala": "gala_fibsem_train.npz"}
METHODS = ("pca", "umap", "tsne")

# No peak may hold more than this share of the used segments. With 54 and 87 segments a
# larger share leaves fewer than 6 (plant) or 9 (fly) segments to every other peak
# together: a spike of a few outliers, not a division of the population into groups a user
# could tell apart in 3D. At most 90 % means the smaller peaks hold at least a tenth of the
# segments, which is what "finds structure" has to mean for a transfer function that
# colours by peak.
MAX_SHARE = 0.90

# Known failure, the bound kept (strict: it turns into an error once fixed). With the
# defaults (persistence 0.05, Scott bandwidth, seed 0):
# - plantseg, PCA: 1 peak holding all 54 cells; with the old preparation too (every column
#   z-scored, positions and duplicates kept), and at every persistence down to 0: the
#   density of the first two principal components is unimodal at Scott's bandwidth (43 of
#   the 54 cells are cut by the crop; 2 peaks appear only below 0.8 x Scott's bandwidth).
# (t-SNE gave 1 peak here while its perplexity was lowered only to the largest workable
# value, 17.3 for 54 rows; at most n / 6 = 9 it gives 2 or 3 peaks for seeds 0-4.)
ONE_PEAK = {
    ("plantseg", "pca"): "PCA of the plant cells' prepared attributes: 1 peak of 54 segments (old preparation: 1 too)",
}


def _cases(methods=METHODS):
    for name in VOLUMES:
        for method in methods:
            reason = ONE_PEAK.get((name, method))
            marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
            yield pytest.param(name, method, marks=marks, id=f"{name}-{method}")


@functools.cache
def _table(name: str) -> vp.SegmentTable:
    with np.load(DATA / FILES[name]) as f:
        labels, image = f["labels"], f["image"]
        spacing = tuple(float(s) for s in f["voxel_size_um"]) if "voxel_size_um" in f.files else None
    return vp.SegmentTable.from_dataframe(vp.measure_segments(labels, image=image, spacing=spacing))


@functools.cache
def _run(name: str, method: str) -> vp.AutoResult:
    return vp.auto_transfer_function(_table(name), method=method, seed=0)


def _counts(res: vp.AutoResult) -> np.ndarray:
    return np.bincount(res.peak[res.used], minlength=res.n_peaks)


@pytest.mark.parametrize(("name", "method"), list(_cases()))
def test_peaks_divide_the_segments(name, method):
    res = _run(name, method)
    counts = _counts(res)
    assert res.used.all()  # measured attributes are finite for every segment
    assert res.n_peaks >= 2, f"{name} {method}: {res.n_peaks} peak, counts {counts.tolist()}"
    share = counts.max() / counts.sum()
    assert share <= MAX_SHARE, f"{name} {method}: the largest peak holds {share:.0%} ({counts.tolist()})"


@pytest.mark.parametrize(("name", "method"), list(_cases(("pca",))))
def test_pca_finds_more_than_one_peak(name, method):
    """One peak colours every segment alike: the transfer function shows nothing.

    The old preparation did this on the 512^3 connectomics cutout (benchmark); on these two
    small volumes it did not: plantseg gives 1 peak with both preparations, gala 2 with the
    old one and 3 with the new, so no test here claims the old preparation was the cause.
    """
    res = _run(name, method)
    assert res.n_peaks > 1, f"PCA on the measured {name} attributes found one peak ({res.preparation.used})"


@pytest.mark.parametrize("name", VOLUMES)
def test_preparation_of_measured_attributes(name):
    """Positions and the volume (voxel_count in other units) never reach the projection."""
    table = _table(name)
    fm, prep = prepare_attributes(table)
    assert {"centroid_z", "centroid_y", "centroid_x"} <= set(prep.excluded)
    assert "near-duplicate of 'voxel_count'" in prep.excluded["volume"]
    assert "voxel_count" in fm.names and not any(n.startswith("centroid") for n in fm.names)
    assert fm.X.shape == (len(table.ids), len(prep.used))
    assert _run(name, "pca").attributes == fm.names
