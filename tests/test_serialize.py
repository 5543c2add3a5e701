"""The JSON layer: atomic saves, numpy scalars, schema errors that name the key, old files."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest

import napari_volume_puzzle as vp
from napari_volume_puzzle import _serialize as js
from napari_volume_puzzle.auto.params import AutoParams
from napari_volume_puzzle.transfer import TransferFunction1D, TransferFunction2D, load_transfer_function


@pytest.fixture(scope="module")
def result():
    puzzle = vp.make_sphere_puzzle(grid=12, shape=96, seed=1)
    return vp.auto_transfer_function(puzzle.features, method="pca", seed=0)


def _same(a, b) -> bool:
    return (
        np.array_equal(a.segment_ids, b.segment_ids)
        and np.array_equal(a.sigma, b.sigma, equal_nan=True)
        and np.array_equal(a.rgba, b.rgba)
        and a.params == b.params
        and a.transfer == b.transfer
    )


# --------------------------------------------------------------------------- atomic writes
def test_failed_save_keeps_the_previous_file(result, tmp_path, monkeypatch):
    path = tmp_path / "r.json"
    result.save(path)
    before = path.read_bytes()

    def disk_full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(js.os, "replace", disk_full)
    with pytest.raises(OSError, match="No space left"):
        result.recolor(result.transfer.with_peak(0, opacity=0.1)).save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]  # no temporary file left
    assert _same(vp.load_result(path), result)


def test_write_failure_midway_keeps_the_previous_file(tmp_path, monkeypatch):
    tf = TransferFunction1D("volume", "magma")
    path = tmp_path / "tf.json"
    tf.save(path)
    before = path.read_bytes()
    real_fdopen = os.fdopen

    class Failing:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

        def write(self, text):
            self.fh.write(text[: len(text) // 2])
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(js.os, "fdopen", lambda *a, **k: Failing(real_fdopen(*a, **k)))
    with pytest.raises(OSError):
        TransferFunction1D("volume", "viridis").save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert load_transfer_function(path) == tf
    assert [p.name for p in tmp_path.iterdir()] == ["tf.json"]


def test_unsaveable_value_fails_before_the_file_is_touched(tmp_path):
    path = tmp_path / "doc.json"
    path.write_text("previous")
    with pytest.raises(TypeError, match=r"auto-params\['x'\]\[1\] is a set"):
        js.write_document(path, {"type": "auto-params", "version": js.FORMAT_VERSION, "x": [1, {2}]})
    assert path.read_text() == "previous"


def test_missing_folder_is_a_clear_error(result, tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        result.save(tmp_path / "no" / "such" / "r.json")


def test_save_keeps_the_permissions_of_the_replaced_file(tmp_path):
    path = tmp_path / "tf.json"
    path.write_text("{}")
    os.chmod(path, 0o640)
    TransferFunction1D("volume").save(path)
    assert (path.stat().st_mode & 0o777) == 0o640


# --------------------------------------------------------------------------- numpy values
def test_numpy_scalars_in_parameters_save_and_load(result, tmp_path):
    params = AutoParams(
        method="umap",
        seed=np.int64(3),
        persistence=np.float32(0.25),
        projection_params={"refine": np.bool_(True), "n_neighbors": np.int64(10), "min_dist": np.float32(0.5)},
    )
    assert params.projection_params == {"refine": True, "n_neighbors": 10, "min_dist": 0.5}
    assert type(params.projection_params["refine"]) is bool
    res = dataclasses.replace(result, params=params)
    path = tmp_path / "r.json"
    res.save(path)
    back = vp.load_result(path)
    assert back.params == params and hash(back.params) == hash(params)


def test_transfer_2d_mix_is_converted_or_refused(tmp_path):
    tf = TransferFunction2D(("a", "b"), mix=np.float32(0.25))
    assert type(tf.mix) is float and tf.mix == 0.25
    path = tmp_path / "tf.json"
    tf.save(path)
    assert load_transfer_function(path) == tf
    with pytest.raises(ValueError, match="mix must be a number, got '0.5'"):
        TransferFunction2D(("a", "b"), mix="0.5")
    with pytest.raises(ValueError, match=r"mix must be in \[0.0, 1.0\]"):
        TransferFunction2D(("a", "b"), mix=1.5)
    with pytest.raises(ValueError, match="range"):
        TransferFunction1D("a", range=(2.0, 1.0))


def test_projection_params_are_read_only():
    p = AutoParams(projection_params={"n_neighbors": 5})
    with pytest.raises(TypeError, match="read-only"):
        p.projection_params["n_neighbors"] = 7  # type: ignore[index]
    assert p.replace(projection_params={"n_neighbors": 7}).projection_params["n_neighbors"] == 7


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("method", "umap2", "method must be one of"),
        ("grid_size", 2048.0, "grid_size must be an integer"),
        ("grid_size", True, "grid_size must be an integer"),
        ("bandwidth", -1.0, "bandwidth must be > 0"),
        ("bandwidth", (1.0, 2.0, 3.0), "one value or one per axis"),
        ("bandwidth", "wide", "bandwidth must be one of"),
        ("persistence", float("nan"), "persistence must be finite"),
        ("persistence", 1.5, r"persistence must be in \[0.0, 1.0\]"),
        ("interpolation", "cubic", "interpolation must be one of"),
        ("seed", -1, "seed must be >= 0"),
        ("standardize", "minmax", "standardize must be one of"),
        ("projection_params", {"x": {1, 2}}, "cannot be saved as JSON"),
    ],
)
def test_bad_parameters_name_the_field(field, value, message):
    with pytest.raises(ValueError, match=message):
        AutoParams(**{field: value})
    with pytest.raises(ValueError, match=message):
        vp.auto_transfer_function(None, **{field: value})  # checked before the table is read


def test_params_and_individual_arguments_together_are_refused(result):
    with pytest.raises(TypeError, match=r"not both .*\['grid_size'\]"):
        vp.auto_transfer_function(None, grid_size=64, params=result.params)


# --------------------------------------------------------------------------- hand-edited files
def _edited(result, tmp_path, edit) -> str:
    doc = result.to_dict()
    edit(doc)
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(doc))
    return str(path)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.pop("sigma"), "lacks the key 'sigma'"),
        (lambda d: d.update(version="2"), "'version' must be an integer"),
        (lambda d: d.update(version=99), "newer napari-volume-puzzle"),
        (lambda d: d.update(type="something"), "not a saved Volume Puzzle result"),
        (
            lambda d: d["sigma"].update(__ndarray__=d["sigma"]["__ndarray__"][:-1]),
            r"\['sigma'\] has .* values for shape",
        ),
        (
            lambda d: d.update(sigma=js.encode_array(np.zeros(len(d["segment_ids"]) - 1))),
            r"\['sigma'\] has shape .* expected",
        ),
        (lambda d: d["params"].update(grid_size="big"), r"\['params'\]: grid_size must be an integer"),
        (lambda d: d["params"].update(colour="red"), r"\['params'\] has unknown key"),
        (lambda d: d["transfer"].pop("peak_opacity"), "lacks the key 'peak_opacity'"),
        (lambda d: d["density"].pop("values"), r"\['density'\] lacks the key"),
        (lambda d: d.update(segment_ids=[-1] * len(d["segment_ids"])), "segment_ids'] must be non-negative"),
        (lambda d: d["rgba"].update(dtype="<U3"), "expected numbers or booleans"),
    ],
)
def test_hand_edited_result_names_the_key(result, tmp_path, edit, message):
    path = _edited(result, tmp_path, edit)
    with pytest.raises(ValueError, match=message) as info:
        vp.load_result(path)
    assert "edited.json" in str(info.value)


def test_truncated_or_binary_file_is_a_clear_error(result, tmp_path):
    path = tmp_path / "r.json"
    result.save(path)
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    with pytest.raises(ValueError, match="not valid JSON .* truncated"):
        vp.load_result(path)
    path.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(ValueError, match="not a text JSON file"):
        vp.load_result(path)
    result.save(path)
    with pytest.raises(ValueError, match="not a saved transfer function"):
        load_transfer_function(path)


def test_format_1_files_still_load(result, tmp_path):
    """A file written before the one JSON layer (format 1: its own type names, params as a dict)."""
    doc = result.to_dict()
    doc["type"], doc["version"] = "volume-puzzle-auto-result", 1
    doc["transfer"]["type"], doc["transfer"]["version"] = "auto", 1
    path = tmp_path / "old.json"
    path.write_text(json.dumps(doc))
    assert _same(vp.load_result(path), result)


def test_round_trip_is_bit_exact(result, tmp_path):
    path = tmp_path / "r.json"
    result.save(path)
    back = vp.load_result(path)
    assert _same(back, result)
    np.testing.assert_array_equal(back.density.values, result.density.values)
    np.testing.assert_array_equal(back.complex.ascending, result.complex.ascending)
    assert json.loads(path.read_text())["version"] == js.FORMAT_VERSION
