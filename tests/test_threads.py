"""numba's parallel kernels entered from two threads at once, on the unsafe threading layer.

numba's ``workqueue`` layer aborts the whole process (SIGABRT) when two threads run
``parallel=True`` kernels at the same time; the package serialises its parallel sections
(``_numba.parallel_section``). Each case runs in a fresh process with
``NUMBA_THREADING_LAYER=workqueue``, so an abort fails the test instead of the suite.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import threading
    import numpy as np
    import numba
    import napari_volume_puzzle as vp
    from napari_volume_puzzle.render.mixture import build_mixture_pyramid, dense_index

    puzzle = vp.make_sphere_puzzle(grid=12, shape=96, seed=0)
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 70_000, size=(64, 64, 64)).astype(np.uint32)  # large ids: the parallel paths
    ref_auto = vp.auto_transfer_function(puzzle.features, method="pca", seed=0)
    ref_dense = dense_index(labels)
    assert numba.threading_layer() == "workqueue", numba.threading_layer()

    errors, results = [], []

    def auto():
        try:
            for _ in range(3):
                res = vp.auto_transfer_function(puzzle.features, method="pca", seed=0)
                results.append(np.array_equal(res.sigma, ref_auto.sigma, equal_nan=True))
        except BaseException as err:
            errors.append(repr(err))

    def dense():
        try:
            for _ in range(3):
                d = dense_index(labels)
                build_mixture_pyramid(d, n_levels=2)
                results.append(np.array_equal(d.index, ref_dense.index))
        except BaseException as err:
            errors.append(repr(err))

    threads = [threading.Thread(target=f) for f in (auto, auto, dense, dense)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert len(results) == 12 and all(results), results
    print("ok", numba.threading_layer())
    """
)


@pytest.mark.slow
def test_parallel_kernels_from_two_threads_on_workqueue():
    env = {**os.environ, "NUMBA_THREADING_LAYER": "workqueue", "NUMBA_NUM_THREADS": "2"}
    proc = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout}\n{proc.stderr[-3000:]}"
    assert proc.stdout.strip().endswith("ok workqueue")
