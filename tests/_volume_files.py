"""Test helpers: one label volume (and image) written in every format the command reads."""

from __future__ import annotations

import numpy as np


def zarr_array(group, name, data, chunks):
    """An array in a zarr group (zarr 3's create_array, zarr 2's create_dataset)."""
    if hasattr(group, "create_array"):
        return group.create_array(name, data=data, chunks=chunks)
    return group.create_dataset(name, data=data, chunks=chunks)


def write_all_formats(folder, labels, image):
    """The same labels (and image) in every format; returns {format: (labels spec, image spec)}."""
    import h5py
    import tifffile
    import zarr

    np.save(folder / "labels.npy", labels)
    np.save(folder / "image.npy", image)
    np.savez(folder / "both.npz", labels=labels, image=image, voxel_size_um=np.array([1.0, 2.0, 3.0]))
    tifffile.imwrite(folder / "labels.tif", labels)
    tifffile.imwrite(folder / "image.tif", image)
    with h5py.File(folder / "both.h5", "w") as f:
        f.create_dataset("volumes/labels", data=labels, chunks=(16, 32, 32))
        f.create_dataset("volumes/raw", data=image, chunks=(16, 32, 32))
    g = zarr.open_group(str(folder / "both.zarr"), mode="w")
    zarr_array(g, "labels", labels, (16, 32, 64))
    zarr_array(g, "image", image, (16, 32, 64))
    return {
        "npy": (folder / "labels.npy", folder / "image.npy"),
        "npz": (folder / "both.npz", f"{folder / 'both.npz'}:image"),
        "tiff": (folder / "labels.tif", folder / "image.tif"),
        "hdf5": (f"{folder / 'both.h5'}:/volumes/labels", f"{folder / 'both.h5'}:volumes/raw"),
        "zarr": (folder / "both.zarr", f"{folder / 'both.zarr'}:image"),
    }


def write_ome_zarr(path, labels, scale=(2.0, 1.0, 0.5), image=None):
    """An OME-Zarr 0.4 image (t, c, z, y, x with one time point and channel) with a labels/ group."""
    import zarr

    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    axes = [{"name": n, "type": t} for n, t in zip("tczyx", ["time", "channel", "space", "space", "space"])]

    def multiscales(name, ndim_axes):
        return [
            {
                "version": "0.4",
                "name": name,
                "axes": ndim_axes,
                "datasets": [
                    {"path": "0", "coordinateTransformations": [{"type": "scale", "scale": [1.0, 1.0, *scale]}]},
                    {
                        "path": "1",
                        "coordinateTransformations": [{"type": "scale", "scale": [1.0, 1.0, *(2 * s for s in scale)]}],
                    },
                ],
            }
        ]

    img = np.zeros(labels.shape, np.uint8) if image is None else image
    zarr_array(root, "0", img[None, None], (1, 1, 16, 32, 64))
    zarr_array(root, "1", img[None, None, ::2, ::2, ::2], (1, 1, 16, 32, 64))
    root.attrs["multiscales"] = multiscales("image", axes)
    lab_group = root.create_group("labels")
    lab_group.attrs["labels"] = ["cells"]
    cells = lab_group.create_group("cells")
    zarr_array(cells, "0", labels[None, None], (1, 1, 16, 32, 64))
    zarr_array(cells, "1", labels[None, None, ::2, ::2, ::2], (1, 1, 16, 32, 64))
    cells.attrs["multiscales"] = multiscales("cells", axes)
    cells.attrs["image-label"] = {"version": "0.4"}
