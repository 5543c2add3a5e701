from . import density, export, geodesic, morse, params, patterns, pipeline, projection
from .density import DensityGrid, kde_grid, select_bandwidth
from .export import result_table
from .geodesic import SigmaResult, geodesic_sigma, linear_sigma, sigma_field, trace_streamline
from .morse import MorseSmaleComplex, morse_smale, persistence_diagram
from .params import AutoParams
from .patterns import Coherence, NeighbourGraph, Pattern, find_patterns, neighbour_graph, spatial_coherence
from .pipeline import AutoResult, auto_transfer_function, load_result
from .projection import METHODS, project

__all__ = [
    "METHODS",
    "AutoParams",
    "AutoResult",
    "Coherence",
    "DensityGrid",
    "MorseSmaleComplex",
    "NeighbourGraph",
    "Pattern",
    "SigmaResult",
    "auto_transfer_function",
    "density",
    "export",
    "find_patterns",
    "geodesic",
    "geodesic_sigma",
    "kde_grid",
    "linear_sigma",
    "load_result",
    "morse",
    "morse_smale",
    "neighbour_graph",
    "params",
    "patterns",
    "persistence_diagram",
    "pipeline",
    "project",
    "projection",
    "result_table",
    "select_bandwidth",
    "sigma_field",
    "spatial_coherence",
    "trace_streamline",
]
