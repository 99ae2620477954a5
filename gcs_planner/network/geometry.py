"""Dense geometry of network edges and paths: x, y, heading, curvature, arc length."""

from __future__ import annotations

import numpy as np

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
    increasing order — by the straight run of edges between them (see Trees.path_via).
    """
    vertices = np.asarray(vertices, dtype=np.int64)
    if len(vertices) < 2:
        v = int(vertices[0]) if len(vertices) else 0
        return {"x": np.array([net.vx[v]]), "y": np.array([net.vy[v]]), "heading": np.array([net.vangle[v]]),
                "curvature": np.zeros(1), "s": np.zeros(1)}
    u, w = vertices[:-1], vertices[1:]
    straight = (net.vline[u] == net.vline[w]) & (w > u)
    curved = ~straight
    ln = np.where(straight, net.vs[w] - net.vs[np.minimum(u, w)], 0.0)
    eid = np.zeros(len(u), np.int64)
    if curved.any():
        eid[curved] = net.edge_ids(u[curved], w[curved])
        ln[curved] = net.e_len[eid[curved]]
    nseg = np.where(curved, np.maximum(2, np.ceil(ln / step_m)).astype(np.int64), 1)
    owner = np.repeat(np.arange(len(u)), nseg)
    first = np.concatenate([[0], np.cumsum(nseg)[:-1]])
    local = np.arange(len(owner)) - first[owner]
    s_in = local / nseg[owner] * ln[owner]
    a = u[owner]
    x = net.vx[a] + s_in * np.cos(net.vangle[a])
    y = net.vy[a] + s_in * np.sin(net.vangle[a])
    hd = net.vangle[a].astype(float).copy()
    k = np.zeros(len(owner))
    c = curved[owner]
    if c.any():
        ce = np.nonzero(curved)[0]
        remap = np.full(len(u), -1)
        remap[ce] = np.arange(len(ce))
        e = eid[ce]
        start = np.column_stack([net.vx[u[ce]], net.vy[u[ce]]])
        wx, wy, wh, wk = cl.world_points_grouped(start, net.vangle[u[ce]], net.e_dpsi[e], net.e_kappa[e], net.sigma,
                                                 s_in[c], remap[owner[c]])
        x[c], y[c], hd[c], k[c] = wx, wy, wh, wk
    s0 = np.concatenate([[0.0], np.cumsum(ln)[:-1]])
    s = s0[owner] + s_in
    last = vertices[-1]
    return {"x": np.append(x, net.vx[last]), "y": np.append(y, net.vy[last]),
            "heading": np.unwrap(np.append(hd, net.vangle[last])), "curvature": np.append(k, 0.0),
            "s": np.append(s, ln.sum())}
