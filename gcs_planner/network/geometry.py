"""Dense geometry of network edges and paths: x, y, heading, curvature, arc length."""

from __future__ import annotations

import numpy as np

from ..arrays import unique
from . import clothoid as cl
from .build import Network

DEFAULT_STEP_M = 10.0


def edge_points(net: Network, edges: np.ndarray, step_m: float = DEFAULT_STEP_M) -> dict[str, np.ndarray]:
    """Points along a chain of consecutive edges (see path_points)."""
    edges = np.asarray(edges, dtype=np.int64)
    if len(edges) == 0:
        return {k: np.zeros(0) for k in ("x", "y", "heading", "curvature", "s")}
    if np.any(net.e_dst[edges[:-1]] != net.e_src[edges[1:]]):
        raise ValueError("edges do not form a chain")
    return path_points(net, np.concatenate([net.e_src[edges[:1]], net.e_dst[edges]]), step_m)


def path_points(net: Network, vertices: np.ndarray, step_m: float = DEFAULT_STEP_M) -> dict[str, np.ndarray]:
    """Dense geometry of a path given as a vertex sequence.

    Consecutive vertices are joined by a network edge, or — when both lie on one line in
    increasing order — by the straight run of edges between them (see Trees.path_via). A straight
    piece contributes its first vertex; a transition its samples every ``step_m`` at most (at least
    two), which depend on the transition alone: they are computed once per network and step and
    kept (``Network.curve_points``), since a vehicle's candidate paths share most of their curves.
    """
    vertices = np.asarray(vertices, dtype=np.int64)
    if len(vertices) < 2:
        v = int(vertices[0]) if len(vertices) else 0
        return {"x": np.array([net.vx[v]]), "y": np.array([net.vy[v]]), "heading": np.array([net.vangle[v]]),
                "curvature": np.zeros(1), "s": np.zeros(1)}
    u, w = vertices[:-1], vertices[1:]
    straight = _straight(net, u, w)
    ln = np.where(straight, net.vs[w] - net.vs[np.minimum(u, w)], 0.0)
    ce = np.flatnonzero(~straight)
    nseg = np.ones(len(u), np.int64)
    pieces = ()
    if len(ce):
        eid = net.edge_ids(u[ce], w[ce])
        ln[ce] = net.e_len[eid]
        pieces = _curve_pieces(net, eid, step_m)
        nseg[ce] = [p.shape[1] for p in pieces]
    first = np.zeros(len(u), np.int64)
    np.cumsum(nseg[:-1], out=first[1:])
    n = int(first[-1] + nseg[-1])
    out = np.empty((5, n + 1))  # x, y, heading, curvature, arc length within the piece
    si = first[straight]
    us = u[straight]
    out[0, si], out[1, si], out[2, si], out[3, si], out[4, si] = net.vx[us], net.vy[us], net.vangle[us], 0.0, 0.0
    if len(ce):
        at = np.concatenate([np.arange(f, f + m) for f, m in zip(first[ce].tolist(), nseg[ce].tolist())])
        out[:, at] = np.concatenate(pieces, axis=1)
    last = vertices[-1]
    out[:4, n] = net.vx[last], net.vy[last], net.vangle[last], 0.0
    s0 = np.concatenate([[0.0], np.cumsum(ln)[:-1]])
    out[4, :n] += np.repeat(s0, nseg)
    out[4, n] = ln.sum()
    return {"x": out[0], "y": out[1], "heading": np.unwrap(out[2]), "curvature": out[3], "s": out[4]}


def prefetch_curves(net: Network, paths: list[np.ndarray], step_m: float = DEFAULT_STEP_M) -> None:
    """Sample the transitions of several paths (vertex sequences, as for path_points) in one pass and keep
    them, so that path_points on each of them then only assembles: what a batch of candidate paths costs
    less together than one at a time (the samples are the same either way)."""
    curved = []
    for vertices in paths:
        vertices = np.asarray(vertices, dtype=np.int64)
        if len(vertices) < 2:
            continue
        u, w = vertices[:-1], vertices[1:]
        c = ~_straight(net, u, w)
        curved.append(net.edge_ids(u[c], w[c]))
    if curved:
        _curve_pieces(net, unique(np.concatenate(curved)), step_m)


def _straight(net: Network, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Which consecutive path vertices u -> w are joined by a straight run of one line (else a transition)."""
    return (net.vline[u] == net.vline[w]) & (w > u)


def _curve_pieces(net: Network, eid: np.ndarray, step_m: float) -> list[np.ndarray]:
    """The samples of each transition ``eid[i]`` as rows x, y, heading, curvature, arc length (from the
    transition's start), from the network's cache; the missing ones are sampled together and kept."""
    cache = net.curve_points
    step = float(step_m)
    keys = [(step, e) for e in eid.tolist()]
    missing = sorted({k[1] for k in keys if k not in cache})
    if missing:
        e = np.asarray(missing, np.int64)
        ln = net.e_len[e]
        nseg = np.maximum(2, np.ceil(ln / step_m)).astype(np.int64)
        owner = np.repeat(np.arange(len(e)), nseg)
        first = np.concatenate([[0], np.cumsum(nseg)[:-1]])
        s_in = (np.arange(len(owner)) - first[owner]) / nseg[owner] * ln[owner]
        src = net.e_src[e]
        start = np.column_stack([net.vx[src], net.vy[src]])
        pts = np.vstack([*cl.world_points_grouped(start, net.vangle[src], net.e_dpsi[e], net.e_kappa[e], net.sigma,
                                                  s_in, owner), s_in])
        for k, (f, m) in enumerate(zip(first.tolist(), nseg.tolist())):
            cache[(step, missing[k])] = pts[:, f:f + m]
    return [cache[k] for k in keys]
