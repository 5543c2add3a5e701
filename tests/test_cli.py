"""The volume-puzzle command: solve a table file, and the demo's screenshot."""

from __future__ import annotations

import numpy as np
import pytest

import napari_volume_puzzle as vp
from napari_volume_puzzle.auto.pipeline import load_result
from napari_volume_puzzle.cli import main
from napari_volume_puzzle.data.synthetic import best_peak_f1


def test_solve_writes_a_result_that_solves_the_puzzle(tmp_path, capsys):
    pz = vp.make_sphere_puzzle(grid=12, shape=60, word="VP", seed=2)
    csv = tmp_path / "cells.csv"
    pz.features.to_csv(csv, index=False)
    out = tmp_path / "res.json"
    assert main(["solve", str(csv), "--method", "pca", "-o", str(out)]) == 0
    res = load_result(out)
    ids = pz.features["label"].to_numpy().astype(np.uint64)
    np.testing.assert_array_equal(np.sort(ids), res.segment_ids)
    truth = dict(zip(ids.tolist(), pz.truth.tolist()))
    f1, _ = best_peak_f1(res.peak, np.array([truth[int(i)] for i in res.segment_ids]))
    assert f1 > 0.95
    assert "peaks" in capsys.readouterr().out


def test_bad_input_is_a_message_not_a_traceback(tmp_path, capsys):
    csv = tmp_path / "tiny.csv"
    csv.write_text("label,a,b\n1,0.0,1.0\n2,1.0,0.0\n")
    assert main(["solve", str(csv), "--method", "pca", "-o", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    # progress lines (stderr) may come first; the error is the last line
    assert err.splitlines()[-1].startswith("volume-puzzle: error:") and "Traceback" not in err
    assert not (tmp_path / "x.json").exists()


@pytest.mark.parametrize("where", ["missing folder", "a folder", "read-only file"])
def test_unusable_output_fails_before_any_work(tmp_path, capsys, monkeypatch, where):
    csv = tmp_path / "cells.csv"
    csv.write_text("label,a,b\n1,0.0,1.0\n2,1.0,0.0\n3,2.0,2.0\n")
    if where == "missing folder":
        out = tmp_path / "no" / "such" / "res.json"
    elif where == "a folder":
        out = tmp_path
    else:
        out = tmp_path / "res.json"
        out.write_text("keep me")
        monkeypatch.setattr("os.access", lambda path, mode: str(path) != str(out))

    def no_work(*args, **kwargs):
        raise AssertionError("the output must be checked before any work starts")

    monkeypatch.setattr(vp, "read_table", no_work)
    assert main(["solve", str(csv), "--method", "pca", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("volume-puzzle: error: --output") and "Traceback" not in err
    if where == "read-only file":
        assert out.read_text() == "keep me"


def test_internal_error_exits_1_with_a_traceback(tmp_path, capsys, monkeypatch):
    csv = tmp_path / "cells.csv"
    csv.write_text("label,a,b\n1,0.0,1.0\n")

    def bug(*args, **kwargs):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(vp, "read_table", bug)
    assert main(["solve", str(csv), "-o", str(tmp_path / "r.json")]) == 1
    err = capsys.readouterr().err
    assert "ZeroDivisionError" in err and "internal error" in err


def test_python_dash_m_runs_the_command(tmp_path):
    import subprocess
    import sys

    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "napari_volume_puzzle",
            "solve",
            str(tmp_path / "missing.csv"),
            "-o",
            str(tmp_path / "r.json"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith("volume-puzzle: error:") and "missing.csv" in proc.stderr


@pytest.mark.gl
def test_demo_saves_a_screenshot_with_the_word(tmp_path, request):
    from conftest import _require_display

    _require_display()
    request.getfixturevalue("qapp")
    import imageio.v3 as iio

    out = tmp_path / "demo.png"
    assert (
        main(
            [
                "demo",
                "--grid",
                "8",
                "--size",
                "64",
                "--word",
                "T",
                "--method",
                "pca",
                "--output",
                str(out),
                "--width",
                "900",
                "--height",
                "640",
                "--max-panels",
                "3",
            ]
        )
        == 0
    )
    img = iio.imread(out)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 600
    res = load_result(out.with_suffix(".json"))
    # every panel shows coloured segments: the picture is not black
    w = img.shape[1] // 3
    for k in range(3):
        panel = img[40:, k * w : (k + 1) * w, :3]
        assert (panel.max(axis=-1) > 60).mean() > 0.005, f"panel {k} is empty"
    assert res.n_peaks >= 2


def test_a_semicolon_file_read_as_commas_is_an_error_naming_the_separator(tmp_path, capsys):
    csv = tmp_path / "cells.csv"
    csv.write_text("label;a;b\n1;0,5;1\n2;1,5;0\n3;2,5;2\n4;3,5;1\n")
    out = tmp_path / "res.json"
    assert main(["solve", str(csv), "--method", "pca", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"volume-puzzle: error: {str(csv)!r}") and "Traceback" not in err
    assert "pass sep=';'" in err
    assert not out.exists()


def test_a_latin1_file_is_an_error_suggesting_an_encoding(tmp_path, capsys):
    csv = tmp_path / "cells.csv"
    csv.write_bytes("label,name,a\n1,caf\u00e9,0.5\n2,th\u00e9,1.5\n3,\u00e9t\u00e9,2.5\n".encode("latin-1"))
    assert main(["solve", str(csv), "--method", "pca", "-o", str(tmp_path / "res.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"volume-puzzle: error: {str(csv)!r} is not UTF-8 text") and "Traceback" not in err
    assert "pass encoding=" in err


# ------------------------------------------------------------------ measure / solve / render

SPACING = (0.3, 0.1, 0.12)


@pytest.fixture(scope="module")
def gala():
    from conftest import DATA

    d = np.load(DATA / "gala_fibsem_train.npz")
    return DATA / "gala_fibsem_train.npz", d["labels"], d["image"]


@pytest.fixture(scope="module")
def gala_result(gala, tmp_path_factory):
    """A result of the vendored FIB-SEM volume (PCA: fast), saved as JSON."""
    _, labels, image = gala
    table = vp.measure_segments(labels, image, spacing=SPACING)
    res = vp.auto_transfer_function(table, method="pca", seed=0)
    out = tmp_path_factory.mktemp("result") / "gala.json"
    res.save(out)
    return out, res


def test_measure_reads_every_format_and_round_trips(tmp_path, gala, capsys):
    from _volume_files import write_all_formats

    _, labels, image = gala
    specs = write_all_formats(tmp_path, labels, image)
    want = vp.measure_segments(labels, image, spacing=SPACING)
    spacing = ",".join(map(str, SPACING))
    for fmt, (lab, img) in specs.items():
        out = tmp_path / f"{fmt}.csv"
        assert main(["measure", str(lab), "--image", str(img), "--spacing", spacing, "-o", str(out)]) == 0, fmt
        captured = capsys.readouterr()
        assert f"87 segments, {len(want.columns) - 1} attributes -> {out}" in captured.out
        assert f"({fmt}," in captured.err  # the labels' description
        got = vp.read_table(out).to_dataframe()
        np.testing.assert_array_equal(got["label"].to_numpy(), want["label"].to_numpy().astype(np.uint64))
        assert list(got.columns) == list(want.columns)
        np.testing.assert_allclose(got.iloc[:, 1:].to_numpy(float), want.iloc[:, 1:].to_numpy(float), rtol=1e-12)
    # Parquet keeps every value exactly, and --chunks measures block by block
    out = tmp_path / "cells.parquet"
    lab, img = specs["npz"]
    assert (
        main(["measure", str(lab), "--image", img, "--spacing", spacing, "--chunks", "16,40,64", "-o", str(out)]) == 0
    )
    got = pd_read_parquet(out)
    geometry = [c for c in want.columns if not c.startswith("intensity")]
    assert got[geometry].equals(want[geometry])
    assert "measured block 48 of 48" in capsys.readouterr().err


def pd_read_parquet(path):
    import pandas as pd

    return pd.read_parquet(path)


def test_measure_bad_inputs_exit_2_with_a_message(tmp_path, gala, capsys):
    import h5py

    _, labels, image = gala
    np.save(tmp_path / "float.npy", image.astype(np.float32))
    np.save(tmp_path / "labels.npy", labels)
    np.save(tmp_path / "small.npy", image[:, :50])
    with h5py.File(tmp_path / "v.h5", "w") as f:
        f.create_dataset("seg", data=labels[:4])
    out = str(tmp_path / "t.csv")
    cases = [
        (["measure", str(tmp_path / "nothing.npy"), "-o", out], "labels file"),
        (["measure", f"{tmp_path / 'v.h5'}:/raw", "-o", out], "has no dataset '/raw'"),
        (["measure", str(tmp_path / "float.npy"), "-o", out], "is not an integer volume"),
        (["measure", str(tmp_path / "labels.npy"), "--image", str(tmp_path / "small.npy"), "-o", out], "differs"),
        (["measure", str(tmp_path / "labels.npy"), "--spacing", "1,2", "-o", out], "--spacing has 2 numbers"),
        (["measure", str(tmp_path / "labels.npy"), "-o", str(tmp_path / "t.json")], "write a table as .csv"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.splitlines()[-1].startswith("volume-puzzle: error:") and message in err, (argv, err)
        assert "Traceback" not in err
    assert not (tmp_path / "t.csv").exists()
    for spacing in ("1,0,1", "a,b,c", "1,2,3,4"):  # argparse: exit 2 and its usage message
        with pytest.raises(SystemExit) as exc:
            main(["measure", str(tmp_path / "labels.npy"), "--spacing", spacing, "-o", out])
        assert exc.value.code == 2
        assert "positive numbers" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["measure", "solve", "render"])
def test_outputs_are_checked_before_any_work(tmp_path, gala, gala_result, monkeypatch, capsys, command):
    path, _, _ = gala

    def no_work(*args, **kwargs):
        raise AssertionError("the outputs must be checked before any work starts")

    monkeypatch.setattr("napari_volume_puzzle.data.volumes.read_volume", no_work)
    missing = tmp_path / "no" / "such"
    argv = {
        "measure": ["measure", str(path), "-o", str(missing / "t.csv")],
        "solve": ["solve", str(path), "-o", str(tmp_path / "r.json"), "--table-out", str(missing / "t.csv")],
        "render": ["render", str(path), "--result", str(gala_result[0]), "-o", str(missing / "p.png")],
    }[command]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("volume-puzzle: error: --") and "does not exist" in err
    assert not (tmp_path / "r.json").exists()


def test_solve_a_label_volume_writes_the_result_and_the_table(tmp_path, gala, capsys):
    path, labels, image = gala
    out, table_out = tmp_path / "r.json", tmp_path / "t.csv"
    argv = ["solve", str(path), "--image", f"{path}:image", "--spacing", "0.3,0.1,0.12", "--method", "pca"]
    assert main([*argv, "-o", str(out), "--table-out", str(table_out)]) == 0
    captured = capsys.readouterr()
    res = load_result(out)
    assert f"87 segments, {res.n_peaks} peaks -> {out}" in captured.out
    assert "measure the segments" in captured.err and "attribute preparation" in captured.err
    # the same result as measure + solve from the table
    want = vp.auto_transfer_function(vp.measure_segments(labels, image, spacing=SPACING), method="pca", seed=0)
    np.testing.assert_array_equal(res.rgba, want.rgba)
    frame = vp.read_table(table_out).to_dataframe()
    np.testing.assert_array_equal(frame["label"].to_numpy(), res.segment_ids)
    np.testing.assert_array_equal(frame["peak"].to_numpy(), res.peak)
    np.testing.assert_array_equal(frame["valley"].to_numpy(), res.valley)
    np.testing.assert_allclose(frame[["embedding_x", "embedding_y"]].to_numpy(), res.embedding, rtol=1e-12)
    np.testing.assert_allclose(frame["sigma"].to_numpy(), res.sigma, rtol=1e-12)
    np.testing.assert_allclose(frame[["red", "green", "blue", "alpha"]].to_numpy(), res.rgba, rtol=1e-6)
    assert "volume" in frame.columns and "intensity_mean" in frame.columns  # the measured attributes too


def test_solve_a_table_with_volume_options_is_bad_input(tmp_path, capsys):
    csv = tmp_path / "cells.csv"
    csv.write_text("label,a,b\n1,0.0,1.0\n2,1.0,0.0\n3,2.0,2.0\n")
    assert main(["solve", str(csv), "--spacing", "1,1,1", "-o", str(tmp_path / "r.json")]) == 2
    assert "--spacing applies to a label volume" in capsys.readouterr().err


def test_quiet_leaves_stderr_empty(tmp_path, gala, capsys):
    path, _, _ = gala
    assert main(["measure", str(path), "-q", "-o", str(tmp_path / "t.csv")]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and "87 segments" in captured.out


def test_render_bad_inputs_exit_2_before_any_rendering(tmp_path, gala, gala_result, monkeypatch, capsys):
    path, labels, _ = gala
    result, res = gala_result
    np.save(tmp_path / "other.npy", np.where(labels > 0, labels.astype(np.uint32) + 1000, 0))
    np.save(tmp_path / "flat.npy", labels[0])
    (tmp_path / "frames").write_text("a file")

    def no_gl(*args, **kwargs):
        raise AssertionError("bad input must be found before OpenGL starts")

    monkeypatch.setattr("napari_volume_puzzle.render.offscreen.use_offscreen_backend", no_gl)
    png = str(tmp_path / "p.png")
    cases = [
        (["render", str(path), "--result", str(tmp_path / "none.json"), "-o", png], "--result"),
        (["render", str(path), "--result", str(result), "-o", str(tmp_path / "p.jpg")], "PNG"),
        (["render", str(path), "--result", str(result), "-o", png, "--highlight", str(res.n_peaks)], "peaks 0.."),
        (["render", str(tmp_path / "other.npy"), "--result", str(result), "-o", png], "a result of another volume"),
        (["render", str(tmp_path / "flat.npy"), "--result", str(result), "-o", png], "must be 3D"),
        (["render", str(path), "--result", str(result), "-o", str(tmp_path / "frames"), "--turntable", "3"], "a file"),
        (["render", str(path), "--result", str(result), "-o", png, "--size", "0,10"], "--size"),
        (["render", str(path), "--result", str(result), "-o", png, "--others-opacity", "2"], "--others-opacity"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.splitlines()[-1].startswith("volume-puzzle: error:") and message in err, (argv, err)
    assert not (tmp_path / "p.png").exists()


def test_no_opengl_is_exit_1_with_the_reasons(tmp_path, gala, gala_result, monkeypatch, capsys):
    from napari_volume_puzzle.render import offscreen

    path, _, _ = gala

    def none(backend):
        raise offscreen.OffscreenBackendError("no OpenGL context for off-screen rendering: egl: nope; xvfb: nope")

    monkeypatch.setattr(offscreen, "use_offscreen_backend", none)
    argv = ["render", str(path), "--result", str(gala_result[0]), "-o", str(tmp_path / "p.png")]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.splitlines()[-1] == (
        "volume-puzzle: error: no OpenGL context for off-screen rendering: egl: nope; xvfb: nope"
    )
    assert "Traceback" not in err


def test_python_dash_m_lists_every_subcommand():
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-m", "napari_volume_puzzle", "--help"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0
    for command in ("demo", "measure", "solve", "render"):
        assert command in proc.stdout


def test_measure_an_ome_zarr_takes_its_labels_image_and_spacing(tmp_path, gala, capsys):
    from _volume_files import write_ome_zarr

    _, labels, image = gala
    write_ome_zarr(tmp_path / "cells.ome.zarr", labels, scale=SPACING, image=image)
    out = tmp_path / "t.csv"
    store = str(tmp_path / "cells.ome.zarr")
    assert main(["measure", store, "--image", store, "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "cells.ome.zarr:labels/cells/0 (ome-zarr, 50x100x200 uint32, lazy)" in err
    assert "cells.ome.zarr:0 (ome-zarr, 50x100x200 uint8, lazy)" in err
    assert f"spacing {SPACING} from the file's metadata" in err
    want = vp.measure_segments(labels, image, spacing=SPACING)
    got = vp.read_table(out).to_dataframe()
    np.testing.assert_allclose(got.iloc[:, 1:].to_numpy(float), want.iloc[:, 1:].to_numpy(float), rtol=1e-12)
