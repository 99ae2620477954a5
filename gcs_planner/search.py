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
    fwd_run: np.ndarray  # first vertex of the straight run of tree edges ending at each vertex
    rev_run: np.ndarray  # last vertex of the straight run of reversed-tree edges starting at each vertex

    def source_index(self, vid: str) -> int:
        return self.sources.index(vid)

    def sink_index(self, key: str) -> int:
        return self.sinks.index(key)

    def length(self, vid: str, key: str) -> float:
        """Shortest path length vehicle -> target replica (inf when unreachable)."""
        return float(self.fwd_dist[self.source_index(vid), self.net.target_vertex[key]])

    def path_via(self, vid: str, key: str, p: int) -> np.ndarray:
        """Junction vertices release -> p -> target (concatenation of the two tree paths).

        Straight runs along one line are collapsed to their end vertices, so consecutive
        junctions are joined either by a straight piece of one line or by one transition edge.
        """
        i = self.source_index(vid)
        j = self.sink_index(key)
        head = walk_runs(self.fwd_pred[i], self.fwd_run[i], p)[::-1]
        tail = walk_runs(self.rev_pred[j], self.rev_run[j], p)
        return np.concatenate([head, tail[1:]])


def walk_runs(pred: np.ndarray, run: np.ndarray, v: int) -> np.ndarray:
    """Follow a tree from ``v`` to its root, jumping over straight runs (Python steps = transitions)."""
    out = [int(v)]
    v = int(v)
    nv = len(pred)
    while True:
        a = int(run[v])
        if a != v:
            out.append(a)
            v = a
        u = int(pred[v])
        if u < 0:
            break
        out.append(u)
        v = u
        if len(out) > nv:
            raise RuntimeError("predecessor cycle")
    return np.array(out, dtype=np.int64)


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
    fd, fp, rd, rp = (np.atleast_2d(a) for a in (fd, fp, rd, rp))
    ar = np.arange(net.n_vertices)
    same_prev = np.zeros(net.n_vertices, bool)
    same_prev[1:] = net.vline[1:] == net.vline[:-1]
    same_next = np.zeros(net.n_vertices, bool)
    same_next[:-1] = same_prev[1:]
    fwd_run = np.empty(fp.shape, dtype=np.int32)
    rev_run = np.empty(rp.shape, dtype=np.int32)
    for k in range(len(fp)):
        straight = (fp[k] == ar - 1) & same_prev
        fwd_run[k] = np.maximum.accumulate(np.where(straight, 0, ar))
    big = net.n_vertices
    for k in range(len(rp)):
        straight = (rp[k] == ar + 1) & same_next
        rev_run[k] = np.minimum.accumulate(np.where(straight, big, ar)[::-1])[::-1]
    return Trees(net=net, sources=tuple(vehicle_ids), sinks=tuple(target_keys), fwd_dist=fd, fwd_pred=fp,
                 rev_dist=rd, rev_pred=rp, fwd_run=fwd_run, rev_run=rev_run)
