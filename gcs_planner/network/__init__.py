"""The Mikado flight network: lines, clothoid transitions, obstacle filtering, CSR graph."""

from .build import Network, build_network, forbidden_parts, free_space
from .geometry import edge_points, path_points, prefetch_curves

__all__ = ["Network", "build_network", "forbidden_parts", "free_space", "edge_points", "path_points",
           "prefetch_curves"]
