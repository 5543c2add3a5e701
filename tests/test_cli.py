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
