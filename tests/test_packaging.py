"""The package installs as a napari plugin and imports without a GUI."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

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
    own = {"auto/_umap.py", "auto/_tsne.py"}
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


@pytest.mark.slow
def test_wheel_contains_the_manifest(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(REPO)],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    (wheel,) = tmp_path.glob("napari_volume_puzzle-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        assert "napari_volume_puzzle/napari.yaml" in names
        packed = zf.read("napari_volume_puzzle/napari.yaml").decode()
        (ep,) = [n for n in names if n.endswith("entry_points.txt")]
        entry_points = zf.read(ep).decode()
    assert packed == (REPO / "napari.yaml").read_text()
    assert "[napari.manifest]" in entry_points
    assert "napari_volume_puzzle:napari.yaml" in entry_points
