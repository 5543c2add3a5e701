"""The napari sample data: valid LayerData that napari's Labels layer accepts and maps."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from napari_volume_puzzle._napari.sample_data import fibre_puzzle_sample, sphere_puzzle_sample
from napari_volume_puzzle.data.synthetic import make_fibre_puzzle, make_sphere_puzzle

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", params=["sphere", "fibre"])
def sample(request):
    if request.param == "sphere":
        return request.param, sphere_puzzle_sample()
    return request.param, fibre_puzzle_sample()


def test_layer_data_shape(sample) -> None:
    which, layer_data = sample
    assert isinstance(layer_data, list) and len(layer_data) == 1
    data, kwargs, kind = layer_data[0]
    assert kind == "labels"
    assert isinstance(data, np.ndarray) and data.ndim == 3 and data.dtype.kind in "iu"
    assert set(kwargs) == {"name", "features", "metadata"}
    features = kwargs["features"]
    # napari's convention: an 'index' column holds the label value of each row
    assert features.columns[0] == "index" and "label" not in features.columns
    ids = features["index"].to_numpy()
    assert ids.dtype == data.dtype and len(np.unique(ids)) == len(ids)
    np.testing.assert_array_equal(np.unique(data)[1:], np.sort(ids))
    meta = kwargs["metadata"]
    json.dumps(meta)
    assert len(meta["truth"]) == len(features)
    expected_rows = 16**3 if which == "sphere" else meta["n_fibres"]
    assert len(features) == expected_rows
    if which == "fibre":
        assert meta["n_fibres"] >= 1400


def test_napari_labels_accepts_and_maps_rows(sample) -> None:
    from napari.layers import Labels

    which, layer_data = sample
    data, kwargs, _ = layer_data[0]
    layer = Labels(data, **kwargs)
    assert layer.name == kwargs["name"]
    assert layer.features.shape == kwargs["features"].shape
    np.testing.assert_array_equal(layer.features["index"], kwargs["features"]["index"])

    # independent truth: regenerate the puzzle and look a segment's row up by its id
    if which == "sphere":
        puzzle = make_sphere_puzzle(grid=16, shape=256, n_attributes=6, word="VP", seed=0)
        column = "attr_3"
    else:
        puzzle = make_fibre_puzzle(shape=256, n_fibres=1500, seed=0)
        column = "diameter"
    z, y, x = np.argwhere(data > 0)[len(puzzle.truth) // 2]
    seg = data[z, y, x]
    row = int(np.flatnonzero(puzzle.features["label"].to_numpy() == seg)[0])
    want = puzzle.features[column].iloc[row]
    # napari's own lookup: the status of that pixel on a 2D slice layer with the table
    plane = Labels(data[z], features=kwargs["features"])
    status = plane.get_status((y, x))["coordinates"]
    assert f"{column}: {want:.3g}" in status, status
    assert layer.metadata["truth"][row] == int(puzzle.truth[row])


def test_manifest_points_at_the_sample_functions() -> None:
    from npe2 import PluginManifest

    manifest = PluginManifest.from_file(REPO / "napari.yaml")
    commands = {c.id: c.python_name for c in manifest.contributions.commands}
    targets = {s.key: commands[s.command] for s in manifest.contributions.sample_data}
    assert targets == {
        "sphere_puzzle": "napari_volume_puzzle._napari.sample_data:sphere_puzzle_sample",
        "fibre_puzzle": "napari_volume_puzzle._napari.sample_data:fibre_puzzle_sample",
    }
    for python_name in targets.values():
        module, func = python_name.split(":")
        assert callable(getattr(importlib.import_module(module), func))


def test_sample_module_and_synthetic_do_not_import_napari() -> None:
    code = (
        "import sys\n"
        "import napari_volume_puzzle._napari.sample_data\n"
        "import napari_volume_puzzle.data.synthetic\n"
        "bad = [m for m in ('napari', 'vispy', 'qtpy', 'PyQt6', 'umap') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
