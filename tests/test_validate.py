"""The shared argument checks: what each accepts, converts and refuses, and what it says."""

from __future__ import annotations

import doctest

import numpy as np
import pytest

from napari_volume_puzzle import _validate as v


def test_docstring_examples():
    result = doctest.testmod(v, optionflags=doctest.ELLIPSIS)
    assert result.attempted >= 8 and result.failed == 0


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: v.as_optional_int(True, "level", low=0), "level must be an integer or None, got True"),
        (lambda: v.as_optional_int(-1, "level", low=0), "level must be >= 0 or None, got -1"),
        (lambda: v.as_optional_float("1", "max_step"), "max_step must be a number or None, got '1'"),
        (lambda: v.as_optional_float(np.inf, "max_step"), "max_step must be finite, got inf"),
        (lambda: v.as_optional_float(0.0, "lr", low=0.0, low_open=True), "lr must be > 0.0 or None, got 0.0"),
    ],
)
def test_optional_scalars_name_none_in_the_message(call, message):
    with pytest.raises(ValueError) as info:
        call()
    assert str(info.value) == message


def test_optional_scalars_accept_none_and_numpy_scalars():
    assert v.as_optional_int(None, "n") is None
    assert v.as_optional_float(None, "x") is None
    out = v.as_optional_int(np.uint8(7), "n", low=1, high=7)
    assert out == 7 and type(out) is int
    out = v.as_optional_float(np.float32(0.25), "x", 0.0, 1.0)
    assert out == 0.25 and type(out) is float


def test_positive_triple_broadcasts_only_when_asked():
    assert v.as_positive_triple(2, "spacing", n=2, broadcast=True) == (2.0, 2.0)
    assert v.as_positive_triple([1, 2], "spacing", n=2) == (1.0, 2.0)
    with pytest.raises(ValueError, match="spacing must have 2 entries"):
        v.as_positive_triple(2.0, "spacing", n=2)
    with pytest.raises(ValueError, match="spacing must have one or 2 entries"):
        v.as_positive_triple((1.0, 2.0, 3.0), "spacing", n=2, broadcast=True)
    with pytest.raises(ValueError, match="finite and positive"):
        v.as_positive_triple(0.0, "spacing", n=2, broadcast=True)


def test_float_array_copy_and_dtype():
    a = np.arange(8, dtype=np.float32).reshape(2, 4)
    same = v.as_float_array(a, "colors", dtype=np.float32, copy=False)
    assert same is a
    copied = v.as_float_array(a, "colors", dtype=np.float32)
    assert copied.dtype == np.float32 and not np.shares_memory(copied, a)
    widened = v.as_float_array(a, "colors", copy=False)  # float64 needs a conversion
    assert widened.dtype == np.float64 and not np.shares_memory(widened, a)
    with pytest.raises(ValueError, match=r"colors must have shape \(n \+ 1, 4\), got \(4, 2\)"):
        v.as_float_array(a.T, "colors", shape=("n + 1", 4))
    with pytest.raises(ValueError, match="needs at least 1 row, got 0"):
        v.as_float_array(np.zeros((0, 4)), "colors", shape=("n + 1", 4), min_rows=1)


def test_grid_values():
    g = [[0, 1, 2], [3, 4, 5]]
    out = v.as_grid(g)
    assert out.dtype == np.float64 and out.flags.c_contiguous and out.tolist() == [[0, 1, 2], [3, 4, 5]]
    with pytest.raises(ValueError, match=r"values must be 2D, got shape \(3,\)"):
        v.as_grid([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"values must have at least 2 nodes per axis, got shape \(1, 5\)"):
        v.as_grid(np.zeros((1, 5)))
    with pytest.raises(ValueError, match="values contains non-finite"):
        v.as_grid(np.array([[0.0, np.nan], [0.0, 0.0]]))


def test_weights():
    w = np.array([1, 0, 3], np.int32)
    out = v.as_weights(w, 3)
    assert out.dtype == np.float64 and out.tolist() == [1.0, 0.0, 3.0] and not np.shares_memory(out, w)
    for bad, message in [
        (np.ones(2), r"weights must have shape \(3,\) to match points, got \(2,\)"),
        (np.array([1.0, -1.0, 1.0]), "weights must be non-negative"),
        (np.zeros(3), "weights must have a positive sum"),
        (np.array([1.0, np.inf, 1.0]), "weights contains non-finite"),
        (np.array(["a", "b", "c"]), "weights must be a real numeric array"),
    ]:
        with pytest.raises(ValueError, match=message):
            v.as_weights(bad, 3)


def test_int_array():
    ids = np.array([3, 1, 2**63 + 5], np.uint64)
    kept = v.as_int_array(ids, "segment_ids", ndim=1, dtype=None)
    assert kept.dtype == np.uint64 and kept.tolist() == ids.tolist() and not np.shares_memory(kept, ids)
    assert v.as_int_array(ids, "segment_ids", dtype=None, copy=False) is ids
    assert v.as_int_array([[1, 2]], "maxima", shape=(None, 2)).dtype == np.int64
    with pytest.raises(ValueError, match="segment_ids must have an integer dtype, got bool"):
        v.as_int_array(np.array([True]), "segment_ids")
    with pytest.raises(ValueError, match="maxima needs at least 1 row, got 0"):
        v.as_int_array(np.zeros((0, 2), int), "maxima", shape=(None, 2), min_rows=1)
    with pytest.raises(ValueError, match=r"peak values must lie in \[0, 3\], got \[0, 9\]"):
        v.as_int_array([0, 9], "peak", low=0, high=3)
    with pytest.raises(ValueError, match=r"ids values must lie in \[1, inf\], got \[0, 2\]"):
        v.as_int_array([0, 2], "ids", low=1)


def test_label_volume():
    vol = np.zeros((2, 3, 4), np.uint16)
    assert v.as_label_volume(vol) is vol  # read, not copied
    mask = np.zeros((2, 3, 4), bool)
    mask[1, 2, 3] = True
    as_u8 = v.as_label_volume(mask)
    assert as_u8.dtype == np.uint8 and np.shares_memory(as_u8, mask) and as_u8[1, 2, 3] == 1
    swapped = np.arange(24, dtype=">u4").reshape(2, 3, 4)
    native = v.as_label_volume(swapped)
    assert native.dtype.isnative and native.tolist() == swapped.tolist()
    assert v.as_label_volume(np.zeros((3, 4), np.int8), ndims=(2, 3)).shape == (3, 4)
    with pytest.raises(ValueError, match=r"labels must be 3D \(Z, Y, X\) or 2D \(Y, X\), got shape \(4,\)"):
        v.as_label_volume(np.zeros(4, np.uint8), ndims=(2, 3))
    with pytest.raises(ValueError, match="index must have an integer dtype, got float32"):
        v.as_label_volume(np.zeros((2, 2, 2), np.float32), "index")
