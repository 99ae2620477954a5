"""Shortest-path trees on a flight network: forward from vehicles, reversed from targets."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import dijkstra

from .network import Network


@dataclass(frozen=True, slots=True, kw_only=True)
class Trees:
    """Distances and predecessors of the shortest-path trees of one network.

    ``fwd_dist[i, p]`` is the length of the shortest path from vehicle ``sources[i]``'s release
    vertex to vertex ``p``; ``rev_dist[j, p]`` the length from ``p`` to target replica ``sinks[j]``.
    """

    net: Network
    sources: tuple[str, ...]
    sinks: tuple[str, ...]
    fwd_dist: np.ndarray
    fwd_pred: np.ndarray
    rev_dist: np.ndarray
    rev_pred: np.ndarray

    def source_index(self, vid: str) -> int:
        return self.sources.index(vid)

    def sink_index(self, key: str) -> int:
        return self.sinks.index(key)

    def length(self, vid: str, key: str) -> float:
        """Shortest path length vehicle -> target replica (inf when unreachable)."""
        return float(self.fwd_dist[self.source_index(vid), self.net.target_vertex[key]])

    def path_via(self, vid: str, key: str, p: int) -> np.ndarray:
        """Vertex sequence release -> p -> target (concatenation of the two tree paths)."""
        i = self.source_index(vid)
        j = self.sink_index(key)
        head = walk(self.fwd_pred[i], p)[::-1]
        tail = walk(self.rev_pred[j], p)
        return np.concatenate([head, tail[1:]])


def walk(pred: np.ndarray, v: int) -> np.ndarray:
    """Follow predecessors from ``v`` to the tree root; returns [v, pred[v], ..., root]."""
    out = [int(v)]
    nv = len(pred)
    while True:
        u = int(pred[out[-1]])
        if u < 0:
            break
        out.append(u)
        if len(out) > nv:
            raise RuntimeError("predecessor cycle")
    return np.array(out, dtype=np.int64)


def shortest_path_trees(net: Network, vehicle_ids: list[str], target_keys: list[str]) -> Trees:
    """2n Dijkstra trees (scipy.sparse.csgraph): forward per vehicle, reversed per target replica."""
    src = [net.release_vertex[v] for v in vehicle_ids]
    dst = [net.target_vertex[k] for k in target_keys]
    fd, fp = dijkstra(net.graph, directed=True, indices=src, return_predecessors=True)
    rd, rp = dijkstra(net.reversed_graph(), directed=True, indices=dst, return_predecessors=True)
    return Trees(net=net, sources=tuple(vehicle_ids), sinks=tuple(target_keys), fwd_dist=np.atleast_2d(fd),
                 fwd_pred=np.atleast_2d(fp), rev_dist=np.atleast_2d(rd), rev_pred=np.atleast_2d(rp))
