"""napari sample data (File > Open Sample > Volume Puzzle): the two synthetic puzzles.

Each function returns napari ``LayerData`` tuples ``[(labels, kwargs, "labels")]``. The
``features`` table follows napari's Labels convention: an ``index`` column holding the
segment id of each row (napari 0.9 looks label value ``v`` up as the row whose ``index``
equals ``v``; without that column row ``i`` would mean label ``i``), then the attribute
columns. There is no separate ``label`` column, so tables built from ``layer.features``
find exactly one id column. ``metadata`` holds the generator's ``meta`` plus ``truth``
(the hidden group of each row, a list aligned with ``features``).

Sizes are chosen so that opening a sample takes well under a second (after the first
compilation of the fibre kernel): the sphere puzzle has the paper's 16^3 = 4096 spheres on
a 256^3 volume (radius 4.8 voxels) instead of 512^3, the fibre puzzle 1500 fibres on 256^3.
"""

from __future__ import annotations

from typing import Any

__all__ = ["fibre_puzzle_sample", "puzzle_layer_data", "sphere_puzzle_sample"]


def puzzle_layer_data(puzzle: Any, name: str) -> list[tuple[Any, dict[str, Any], str]]:
    """napari LayerData for a :class:`~napari_volume_puzzle.data.synthetic.Puzzle`.

    Parameters
    ----------
    puzzle : Puzzle
        A generated puzzle (its arrays are not copied and not modified).
    name : str
        Layer name.

    Returns
    -------
    list of (numpy.ndarray, dict, str)
        One ``(labels, {"name", "features", "metadata"}, "labels")`` tuple.
    """
    features = puzzle.features.rename(columns={"label": "index"})
    metadata = dict(puzzle.meta)
    metadata["truth"] = [int(v) for v in puzzle.truth]
    return [(puzzle.labels, {"name": name, "features": features, "metadata": metadata}, "labels")]


def sphere_puzzle_sample() -> list[tuple[Any, dict[str, Any], str]]:
    """The sphere puzzle: 16^3 spheres on 256^3, six attributes, the hidden word "VP"."""
    from napari_volume_puzzle.data.synthetic import make_sphere_puzzle

    puzzle = make_sphere_puzzle(grid=16, shape=256, n_attributes=6, word="VP", seed=0)
    return puzzle_layer_data(puzzle, "sphere puzzle")


def fibre_puzzle_sample() -> list[tuple[Any, dict[str, Any], str]]:
    """The fibre puzzle: 1500 fibres on 256^3 in six plies of three orientation families."""
    from napari_volume_puzzle.data.synthetic import make_fibre_puzzle

    puzzle = make_fibre_puzzle(shape=256, n_fibres=1500, seed=0)
    return puzzle_layer_data(puzzle, "fibre puzzle")
