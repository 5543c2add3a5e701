"""Real dense segmentations for benchmarks, kept outside the repository and rebuilt here.

The small real volumes (plant cells, 54 segments; fly FIB-SEM, 87 segments) are vendored
under ``tests/data``. A dense connectomics volume is too large to vendor, so this script
rebuilds it into a cache folder and the benchmarks load it from there:

``connectomics``
    A 512 x 512 x 512 cutout of an early automatic segmentation of mouse visual cortex
    (pinky40, the predecessor of the MICrONS pinky100 segmentation), 2,523 segments with
    ids up to ~9.8e7 (above 65535 and 2**24), voxel size 40 x 32 x 32 nm (z, y, x). It
    ships as ``benchmarks/connectomics.npy.ckl.gz`` in seung-lab/connected-components-3d
    (LGPL-3.0), compressed with crackle (``pip install crackle-codec``).

Usage::

    python benchmarks/realdata.py                   # download (pinned commit), verify, decode
    python benchmarks/realdata.py --from FILE       # or decode a copy of the .ckl.gz you have

The cache folder is ``$NAPARI_VOLUME_PUZZLE_DATA``, else ``~/.cache/napari-volume-puzzle``.
The download is checked against its SHA-256 before anything is decoded, and the decoded
volume is written atomically as ``connectomics_512.npz`` (``labels`` uint32 in z, y, x
order, C-contiguous, and ``voxel_size_nm``). Benchmarks call :func:`load` and skip the
real-data figures, saying how to rebuild, when the file is missing.
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import os
import sys
import tempfile
import urllib.request
from pathlib import Path

import numpy as np

COMMIT = "18a563c0596b201e47af3e62ae4f98d4a2b746a3"
URL = f"https://raw.githubusercontent.com/seung-lab/connected-components-3d/{COMMIT}/benchmarks/connectomics.npy.ckl.gz"
SHA256 = "fd9c7450eb08bdf2d4b7dc3bf7de4827b21fdce76e4c6619818598c1be724403"
NAME = "connectomics_512.npz"
VOXEL_SIZE_NM = (40.0, 32.0, 32.0)  # z, y, x
N_SEGMENTS = 2523


def cache_dir() -> Path:
    """``$NAPARI_VOLUME_PUZZLE_DATA``, else ``~/.cache/napari-volume-puzzle``."""
    env = os.environ.get("NAPARI_VOLUME_PUZZLE_DATA")
    return Path(env) if env else Path.home() / ".cache" / "napari-volume-puzzle"


def path() -> Path:
    return cache_dir() / NAME


def rebuild_hint() -> str:
    return f"{path()} is missing: rebuild it with `python benchmarks/realdata.py` (see its docstring)"


def load() -> tuple[np.ndarray, tuple[float, float, float]] | None:
    """The connectomics volume ``(labels (512, 512, 512) uint32 zyx, voxel size nm)``, or None."""
    p = path()
    if not p.is_file():
        return None
    with np.load(p) as f:
        return f["labels"], tuple(float(v) for v in f["voxel_size_nm"])  # type: ignore[return-value]


def require(benchmark: str) -> np.ndarray:
    """The connectomics labels, or exit naming ``benchmark`` and how to rebuild them."""
    loaded = load()
    if loaded is None:
        raise SystemExit(f"{benchmark}: {rebuild_hint()} (or --quick)")
    return loaded[0]


def decode(compressed: bytes) -> np.ndarray:
    """The .ckl.gz bytes as a C-contiguous (z, y, x) uint32 volume."""
    digest = hashlib.sha256(compressed).hexdigest()
    if digest != SHA256:
        raise SystemExit(f"realdata: SHA-256 mismatch ({digest}, expected {SHA256}): not the pinned file")
    try:
        import crackle
    except ImportError:
        raise SystemExit("realdata: decoding needs crackle: pip install crackle-codec") from None
    vol = crackle.decompress(gzip.decompress(compressed))  # (x, y, z), Fortran order
    vol = np.ascontiguousarray(np.asarray(vol).T)  # (z, y, x), C order
    return vol.astype(np.uint32, copy=False)


def write(vol: np.ndarray, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".tmp-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, labels=vol, voxel_size_nm=np.asarray(VOXEL_SIZE_NM))
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--from", dest="source", type=Path, help="a local copy of connectomics.npy.ckl.gz")
    ap.add_argument("--force", action="store_true", help="rebuild even if the file exists")
    args = ap.parse_args(argv)
    target = path()
    if target.is_file() and not args.force:
        print(f"realdata: {target} exists (use --force to rebuild)")
        return 0
    if args.source is not None:
        compressed = args.source.read_bytes()
    else:
        print(f"realdata: downloading {URL}")
        with urllib.request.urlopen(URL, timeout=120) as r:
            compressed = r.read()
    vol = decode(compressed)
    n = np.unique(vol).size - 1
    if vol.shape != (512, 512, 512) or n != N_SEGMENTS:
        raise SystemExit(f"realdata: unexpected volume {vol.shape} with {n} segments")
    write(vol, target)
    print(f"realdata: wrote {target} ({vol.shape}, {vol.dtype}, {n} segments, voxel {VOXEL_SIZE_NM} nm)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
