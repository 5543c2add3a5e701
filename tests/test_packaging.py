"""The package installs as a napari plugin and imports without a GUI."""

from __future__ import annotations

import base64
import hashlib
import importlib.metadata as md
import json
import logging
import os
import re
import shutil
import stat
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

REPO = Path(__file__).resolve().parents[1]
log = logging.getLogger(__name__)

HEAVY = (
    "PyQt6",
    "PyQt5",
    "PySide6",
    "PySide2",
    "qtpy",
    "napari",
    "vispy",
    "umap",
    "pynndescent",
    "magicgui",
    "openTSNE",
)


def _modules_after(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", code + "\nimport sys, json; print(json.dumps(sorted(sys.modules)))"],
        capture_output=True,
        text=True,
        check=True,
        cwd=REPO,
    )
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


#: compiled on first use only: the numeric modules import their kernels lazily
JIT = ("numba", "llvmlite")

PACKAGE = REPO / "src" / "napari_volume_puzzle"


def _heavy(mods: set[str], also: tuple[str, ...] = ()) -> list[str]:
    return sorted(m for m in mods if m.split(".")[0] in HEAVY + also)


def test_import_pulls_no_gui_napari_umap_or_numba():
    mods = _modules_after("import napari_volume_puzzle as vp; vp.__version__")
    assert "napari_volume_puzzle" in mods
    assert _heavy(mods, JIT) == []


@pytest.mark.parametrize(
    "module",
    [
        "data.table",
        "data.measure",
        "data.synthetic",
        "data.dense",
        "auto.density",
        "auto.morse",
        "auto.geodesic",
        "auto.projection",
        "auto.params",
        "auto.pipeline",
        "transfer",
        "render.mixture",
        "render.reference",
        "render._textures",
        "render._limits",
        "_validate",
    ],
)
def test_numeric_modules_import_without_gui_or_numba(module):
    path = PACKAGE / (module.replace(".", "/") + ".py")
    if not path.exists():
        pytest.fail(f"{module} is missing")
    mods = _modules_after(f"import napari_volume_puzzle.{module}")
    assert f"napari_volume_puzzle.{module}" in mods
    assert _heavy(mods, JIT) == [], f"{module} imports {_heavy(mods, JIT)}"


def test_numba_kernels_live_in_kernel_modules():
    """Every jitted function sits in a private ``_<module>_kernels.py`` beside its public
    module (the UMAP and t-SNE implementation modules are private kernels themselves)."""
    jitted = sorted(
        p.relative_to(PACKAGE).as_posix() for p in PACKAGE.rglob("*.py") if re.search(r"\bnjit\b", p.read_text())
    )
    # the UMAP and t-SNE implementations; _numba.py compiles kernels (twins) and defines none
    own = {"auto/_umap.py", "auto/_tsne.py", "_numba.py"}
    assert "data/_measure_kernels.py" in jitted and "render/_mixture_kernels.py" in jitted
    for rel in jitted:
        if rel in own:
            continue
        folder, _, name = rel.rpartition("/")
        assert re.fullmatch(r"_(\w+)_kernels\.py", name), f"{rel} defines numba kernels"
        stem = name[1 : -len("_kernels.py")]
        candidates = [PACKAGE / folder / f"{stem}.py", PACKAGE / folder / f"_{stem}.py"]  # public or private user
        public = next((c for c in candidates if c.exists()), None)
        assert public is not None, f"{rel} has no module beside it that uses it"
        text = (PACKAGE / rel).read_text()
        assert "@njit(cache=True" in text and "@numba.njit" not in text, rel
        assert not re.search(r"^(import numba|from numba)", public.read_text(), re.M), public


def test_manifest_validates_on_installed_plugin():
    npe2 = Path(sys.executable).with_name("npe2")
    res = subprocess.run([str(npe2), "validate", "napari-volume-puzzle"], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "valid" in (res.stdout + res.stderr).lower()


def test_installed_manifest_is_the_top_level_one():
    from npe2 import PluginManifest

    pm = PluginManifest.from_distribution("napari-volume-puzzle")
    top = PluginManifest.from_file(REPO / "napari.yaml")
    assert pm.name == top.name == "napari-volume-puzzle"
    assert pm.contributions == top.contributions
    # every command points to an importable callable
    for cmd in pm.contributions.commands:
        module, _, attr = cmd.python_name.partition(":")
        mod = __import__(module, fromlist=[attr])
        assert callable(getattr(mod, attr)), cmd.python_name


def test_packaged_manifest_is_a_copy_of_the_top_level_one():
    """The manifest inside the package is a real file, byte for byte the top-level one."""
    packaged = REPO / "src" / "napari_volume_puzzle" / "napari.yaml"
    assert not packaged.is_symlink()
    assert packaged.is_file()
    assert packaged.read_bytes() == (REPO / "napari.yaml").read_bytes()


# --------------------------------------------------------------------------------------
# the wheel
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel of the working tree, built without its dependencies from a clean copy of the sources.

    A copy, so that what an earlier build left in the tree (``build/``, ``*.egg-info``,
    which setuptools would pack again) cannot hide a file missing from the package data.
    """
    tree = tmp_path_factory.mktemp("sdist-tree")
    for name in ("pyproject.toml", "README.md", "LICENSE", "napari.yaml"):
        shutil.copy2(REPO / name, tree / name)
    junk = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "*.nbi", "*.nbc")
    shutil.copytree(REPO / "src", tree / "src", ignore=junk)
    out = tmp_path_factory.mktemp("wheel")
    res = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(tree)],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    (whl,) = out.glob("napari_volume_puzzle-*.whl")
    return whl


def _is_link(info: zipfile.ZipInfo) -> bool:
    return stat.S_ISLNK(info.external_attr >> 16)


@pytest.mark.slow
def test_wheel_contains_the_manifest(wheel):
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        assert "napari_volume_puzzle/napari.yaml" in names
        info = zf.getinfo("napari_volume_puzzle/napari.yaml")
        assert not _is_link(info), "napari.yaml is packed as a symbolic link"
        packed = zf.read(info)
        (ep,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
        entry_points = zf.read(ep).decode()
    assert packed == (REPO / "napari.yaml").read_bytes()
    assert "[napari.manifest]" in entry_points
    assert "napari_volume_puzzle:napari.yaml" in entry_points


@pytest.mark.slow
def test_wheel_contains_the_package_data(wheel):
    src = REPO / "src"
    pkg = src / "napari_volume_puzzle"
    stubs = sorted(p.relative_to(src).as_posix() for p in pkg.rglob("*.pyi"))
    shaders = sorted(p.relative_to(src).as_posix() for p in (pkg / "render" / "shaders").iterdir() if p.is_file())
    # what the source tree holds, so that a new stub or shader is checked too
    assert "napari_volume_puzzle/__init__.pyi" in stubs and len(stubs) >= 4
    assert len(shaders) >= 2 and any(s.endswith(".frag") for s in shaders) and any(s.endswith(".vert") for s in shaders)
    with zipfile.ZipFile(wheel) as zf:
        infos = {i.filename: i for i in zf.infolist()}
        for name in ["napari_volume_puzzle/py.typed", *stubs, *shaders]:
            assert name in infos, f"{name} is not in the wheel"
            assert not _is_link(infos[name]), f"{name} is packed as a link"
            assert zf.read(name) == (src / name).read_bytes(), f"{name} differs from the source"


# --------------------------------------------------------------------------------------
# the plugin installed from its wheel into a clean environment, as the napari hub would
# --------------------------------------------------------------------------------------


def _wheel_name(dist: md.Distribution) -> str:
    """``name-version-tags.whl``, the tags compressed from the ``Tag:`` lines of ``WHEEL``."""
    name = re.sub(r"[-_.]+", "_", dist.metadata["Name"])
    lines = (dist.read_text("WHEEL") or "").splitlines()
    tags = [line.split(":", 1)[1].strip().split("-") for line in lines if line.startswith("Tag:")]
    assert tags and all(len(t) == 3 for t in tags), f"{name} {dist.version} was not installed from a wheel"
    parts = [".".join(dict.fromkeys(t[k] for t in tags)) for k in range(3)]
    return f"{name}-{dist.version}-{'-'.join(parts)}.whl"


def _record_hash(data: bytes) -> str:
    return "sha256=" + base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()


def _repack(dist: md.Distribution, out: Path) -> Path:
    """Pack an installed distribution back into a wheel (its files as RECORD lists them).

    Console scripts are left out (pip writes them again from ``entry_points.txt``), as
    are byte-code caches and the installer's own files.
    """
    skip_meta = {"INSTALLER", "REQUESTED", "RECORD", "direct_url.json"}
    root = Path(dist.locate_file(""))
    files = dist.files or []
    path = out / _wheel_name(dist)
    record: list[str] = []
    info_dir = None
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as zf:
        for f in files:
            rel = f.as_posix()
            parts = f.parts
            if rel.startswith("../") or os.path.isabs(rel) or "__pycache__" in parts:
                continue
            if parts[0].endswith(".dist-info"):
                info_dir = parts[0]
                if len(parts) == 2 and parts[1] in skip_meta:
                    continue
            full = root / rel
            if not full.is_file():
                continue
            data = full.read_bytes()
            zf.writestr(rel, data)
            record.append(f"{rel},{_record_hash(data)},{len(data)}")
        assert info_dir is not None, f"{dist.metadata['Name']} lists no .dist-info files"
        record.append(f"{info_dir}/RECORD,,")
        zf.writestr(f"{info_dir}/RECORD", "\n".join(record) + "\n")
    return path


def _dependency_closure(requirements: list[str]) -> dict[str, md.Distribution]:
    """The installed distributions that ``requirements`` need, transitively (markers and extras applied)."""
    found: dict[str, md.Distribution] = {}
    extras_done: dict[str, set[str]] = {}
    todo = [(Requirement(r), "") for r in requirements]
    while todo:
        req, extra = todo.pop()
        if req.marker is not None and not req.marker.evaluate({"extra": extra}):
            continue
        key = str(canonicalize_name(req.name))
        dist = found.get(key)
        if dist is None:
            try:
                dist = md.distribution(req.name)
            except md.PackageNotFoundError:
                pytest.fail(f"{req} is needed by the plugin but not installed in the test environment", pytrace=False)
            assert req.specifier.contains(dist.version, prereleases=True), (
                f"installed {req.name} {dist.version} does not satisfy {req}"
            )
            found[key] = dist
        wanted = {"", *req.extras} - extras_done.setdefault(key, set())
        extras_done[key] |= wanted
        for sub in dist.requires or []:
            for e in wanted:
                todo.append((Requirement(sub), e))
    return found


def _clean_env(**extra: str) -> dict[str, str]:
    """The environment minus everything that could leak the test's own packages or pip settings."""
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith("PIP_")
        and k not in {"PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "VIRTUAL_ENV", "PYTHONUSERBASE"}
    }
    env.update(PIP_CONFIG_FILE=os.devnull, PYTHONNOUSERSITE="1", COLUMNS="200", **extra)
    return env


HUB_SESSION = r"""
import json
import sys

import numpy as np
import pandas as pd

import napari
import napari_volume_puzzle

out = {"package_file": napari_volume_puzzle.__file__}
viewer = napari.Viewer(show=True)
try:
    sample = viewer.open_sample("napari-volume-puzzle", "sphere_puzzle")
    out["sample"] = [
        {
            "type": type(layer).__name__,
            "name": layer.name,
            "shape": list(layer.data.shape),
            "columns": list(layer.features.columns),
            "index": [int(v) for v in layer.features["index"]] if "index" in layer.features else None,
            "ids": [int(v) for v in np.unique(layer.data)],
        }
        for layer in sample
    ]
    dock, widget = viewer.window.add_plugin_dock_widget("napari-volume-puzzle", "Volume Puzzle")
    out["widget"] = {
        "type": type(widget).__name__,
        "file": sys.modules[type(widget).__module__].__file__,
        "layer": None if widget.layer is None else widget.layer.name,
        "table_rows": None if widget.table is None else len(widget.table),
    }
    cells = viewer.add_labels(np.array([[[0, 5001], [5003, 7777]]], dtype=np.uint32), name="cells")
    path = sys.argv[1]
    pd.DataFrame({"label": [7777, 5001, 5003], "volume": [3.5, 1.25, 2.0]}).to_csv(path, index=False)
    n_layers = len(viewer.layers)
    opened = viewer.open(path, plugin="napari-volume-puzzle")
    out["reader"] = {
        "returned": len(opened),
        "layers_added": len(viewer.layers) - n_layers,
        "cells_features": {str(k): v for k, v in cells.features.to_dict(orient="list").items()},
        "cells_table": type(cells.metadata.get("segment_table")).__name__,
        "sample_columns_after": list(sample[0].features.columns),
    }
finally:
    viewer.close()
print("RESULT " + json.dumps(out))
"""


@pytest.mark.slow
def test_plugin_installs_from_its_wheel_and_runs_in_napari(wheel, tmp_path):
    """Install the wheel into a new virtualenv and use the plugin as napari's plugin hub user would.

    The wheel is installed with its declared dependencies, resolved by pip, offline: pip's
    HTTP cache is not something every machine keeps, and downloading napari's whole stack
    for every test run takes minutes. So the dependencies come from this test's own
    environment instead, each installed distribution packed back into a wheel (only those
    the plugin's metadata requires, transitively, plus PyQt6 for napari's window), and pip
    installs with ``--no-index --only-binary=:all:`` from that folder. A dependency the
    wheel fails to declare is therefore missing in the new environment, as it would be for
    a user; what this does not check is that the declared lower bounds resolve on PyPI.
    """
    if not os.environ.get("DISPLAY"):
        pytest.fail("needs an X display for napari's window: run it through `make test` (Xvfb)", pytrace=False)
    with zipfile.ZipFile(wheel) as zf:
        (meta,) = [n for n in zf.namelist() if n.endswith(".dist-info/METADATA")]
        metadata = zf.read(meta).decode()
    requires = [line.split(":", 1)[1].strip() for line in metadata.splitlines() if line.startswith("Requires-Dist:")]
    requires = [
        r for r in requires if not (Requirement(r).marker and not Requirement(r).marker.evaluate({"extra": ""}))
    ]
    assert any(canonicalize_name(Requirement(r).name) == "napari" for r in requires)
    t0 = time.perf_counter()
    house = tmp_path / "wheelhouse"
    house.mkdir()
    closure = _dependency_closure([*requires, "PyQt6"])
    assert "napari-volume-puzzle" not in closure
    for dist in closure.values():
        _repack(dist, house)
    log.info("%d dependencies packed in %.0f s", len(closure), time.perf_counter() - t0)

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, env=_clean_env())
    py = venv / "bin" / "python"
    env = _clean_env(NAPARI_CONFIG=str(tmp_path / "napari-settings.yaml"))
    install = [str(py), "-m", "pip", "install", "-q", "--no-compile", "--no-index", "--only-binary=:all:"]
    install += ["--find-links", str(house)]
    res = subprocess.run([*install, str(wheel), "PyQt6"], capture_output=True, text=True, env=env, timeout=900)
    assert res.returncode == 0, res.stdout + res.stderr
    shutil.rmtree(house)  # about a gigabyte; the venv stays for a post-mortem
    log.info("venv and install: %.0f s", time.perf_counter() - t0)
    res = subprocess.run([str(py), "-m", "pip", "check"], capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stdout + res.stderr

    # npe2 sees the plugin and its contributions
    fields = "name,version,npe2,contributions.widgets,contributions.readers,contributions.sample_data"
    res = subprocess.run(
        [str(py), "-m", "npe2", "list", "--format", "json", "--fields", fields],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    (ours,) = [p for p in json.loads(res.stdout) if p["name"] == "napari-volume-puzzle"]
    from napari_volume_puzzle import __version__

    assert ours["version"] == __version__ and ours["npe2"] is True
    assert [(w["command"], w["display_name"]) for w in ours["contributions.widgets"]] == [
        ("napari-volume-puzzle.volume_puzzle_widget", "Volume Puzzle")
    ]
    (reader,) = ours["contributions.readers"]
    assert reader["command"] == "napari-volume-puzzle.get_table_reader"
    assert sorted(reader["filename_patterns"]) == ["*.csv", "*.parquet", "*.pq"]
    assert [s["key"] for s in ours["contributions.sample_data"]] == ["sphere_puzzle", "fibre_puzzle"]

    log.info("npe2 list: %.0f s", time.perf_counter() - t0)

    # a napari session: sample, dock widget, table reader
    script = tmp_path / "hub_session.py"
    script.write_text(HUB_SESSION)
    res = subprocess.run(
        [str(py), str(script), str(tmp_path / "cells.csv")],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=600,
    )
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    log.info("napari session: %.0f s", time.perf_counter() - t0)
    (line,) = [ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")]
    out = json.loads(line.removeprefix("RESULT "))

    site = venv.resolve()
    assert Path(out["package_file"]).resolve().is_relative_to(site)  # the installed wheel, not the source tree
    (layer,) = out["sample"]
    assert layer["type"] == "Labels" and layer["name"] == "sphere puzzle"
    assert layer["shape"] == [256, 256, 256]
    assert layer["columns"] == ["index"] + [f"attr_{i}" for i in range(6)]
    assert len(layer["ids"]) == 16**3 + 1 and layer["ids"][0] == 0  # background and the 16^3 spheres
    assert sorted(layer["index"]) == layer["ids"][1:]  # one feature row per sphere id (napari's convention)

    widget = out["widget"]
    assert widget["type"] == "VolumePuzzleWidget"
    assert Path(widget["file"]).resolve().is_relative_to(site)
    assert widget["layer"] == "sphere puzzle" and widget["table_rows"] == 16**3

    reader_out = out["reader"]
    assert reader_out["returned"] == 0 and reader_out["layers_added"] == 0  # the table lands on a layer
    assert reader_out["cells_table"] == "SegmentTable"
    features = reader_out["cells_features"]
    assert sorted(features) == ["index", "volume"]
    assert dict(zip(features["index"], features["volume"])) == {5001: 1.25, 5003: 2.0, 7777: 3.5}
    assert reader_out["sample_columns_after"] == layer["columns"]  # the other layer is left alone


def test_api_reference_lists_every_top_level_name():
    """docs/api/index.md names everything ``import napari_volume_puzzle`` exports (the stub's ``__all__``)."""
    import ast

    stub = ast.parse((REPO / "src" / "napari_volume_puzzle" / "__init__.pyi").read_text())
    (exported,) = [
        ast.literal_eval(node.value)
        for node in stub.body
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "__all__" for t in node.targets)
    ]
    assert "SegmentTable" in exported and len(exported) > 20
    page = (REPO / "docs" / "api" / "index.md").read_text()
    missing = [name for name in exported if f"`{name}`" not in page]
    assert missing == [], f"docs/api/index.md does not list {missing}"
