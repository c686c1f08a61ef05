"""Shortest free-path (geodesic) distances in a maze, for judging a learned metric.

The ball's free space is the set of centres at least ``radius`` from every wall
cell and inside the outer ring. It is sampled on a square grid of ``resolution``
world units; neighbouring free nodes (8-connected) are joined by edges of their
Euclidean length, and distances come from Dijkstra's algorithm (scipy). Grid
paths are at most ~8% longer than the true
shortest path (at 22.5 degrees) and exact along the axes and diagonals; the distance table uses
them for rank correlations, which that bias barely moves.

Coordinates are gymnasium-robotics' world frame with unit cells: cell (row i,
col j) of a map with R rows and C columns has centre x = j + 0.5 - C / 2,
y = R / 2 - i - 0.5 (as ``latentnn.envs.pointmaze.cell_to_xy``).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

_NEIGHBOURS = ((0, 1), (1, 0), (1, 1), (1, -1))


def free_mask(maze_map, xs: np.ndarray, ys: np.ndarray, radius: float) -> np.ndarray:
    """bool [len(ys), len(xs)]: grid point (y, x) keeps a ball of ``radius`` clear of
    every wall cell (map value 1) and of the map's border."""
    grid = np.asarray(maze_map)
    rows, cols = grid.shape
    gx, gy = np.meshgrid(xs, ys)
    free = (np.abs(gx) < cols / 2 - radius) & (np.abs(gy) < rows / 2 - radius)
    for i, j in zip(*np.nonzero(grid == 1)):
        cx, cy = j + 0.5 - cols / 2, rows / 2 - i - 0.5
        dx = np.maximum(np.abs(gx - cx) - 0.5, 0.0)
        dy = np.maximum(np.abs(gy - cy) - 0.5, 0.0)
        free &= np.hypot(dx, dy) >= radius
    return free


class GeodesicMap:
    """Geodesic distances between free world points of one maze."""

    def __init__(self, maze_map, radius: float = 0.1, resolution: float = 0.05) -> None:
        grid = np.asarray(maze_map)
        rows, cols = grid.shape
        self.resolution = float(resolution)
        self.xs = np.arange(-cols / 2, cols / 2 + 1e-9, resolution)
        self.ys = np.arange(-rows / 2, rows / 2 + 1e-9, resolution)
        self.free = free_mask(grid, self.xs, self.ys, radius)
        ny, nx = self.free.shape
        node = -np.ones((ny, nx), dtype=np.int64)
        node[self.free] = np.arange(int(self.free.sum()))
        self._node = node
        self._points = np.stack(np.meshgrid(self.xs, self.ys), -1)[self.free]  # [N, 2]
        self._tree = cKDTree(self._points)
        src, dst, w = [], [], []
        padded = np.pad(node, 1, constant_values=-1)  # -1 = no node beyond the grid
        a = node
        for dy, dx in _NEIGHBOURS:
            b = padded[1 + dy : 1 + dy + ny, 1 + dx : 1 + dx + nx]
            ok = (a >= 0) & (b >= 0)
            src.append(a[ok])
            dst.append(b[ok])
            w.append(np.full(int(ok.sum()), resolution * np.hypot(dx, dy)))
        n = len(self._points)
        src_a, dst_a, w_a = (np.concatenate(x) for x in (src, dst, w))
        self._graph = coo_matrix((w_a, (src_a, dst_a)), shape=(n, n)).tocsr()

    def nearest_node(self, xy) -> np.ndarray:
        """int64 [...]: the free grid node nearest each world point (float [..., 2])."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return self._tree.query(xy)[1].astype(np.int64)

    def distances(self, xy1, xy2) -> np.ndarray:
        """float64 [N]: geodesic distance between each pair (xy1[k], xy2[k]) of world
        points (each float [N, 2]); inf where no free path joins them."""
        n1, n2 = self.nearest_node(xy1), self.nearest_node(xy2)
        sources, inverse = np.unique(n1, return_inverse=True)
        table = dijkstra(self._graph, directed=False, indices=sources)
        return table[inverse, n2]

    def distance_to_set(self, points, targets) -> np.ndarray:
        """float64 [N]: geodesic distance from each world point (float [N, 2]) to the
        nearest of ``targets`` (float [M, 2]); one multi-source Dijkstra."""
        sources = np.unique(self.nearest_node(targets))
        table = dijkstra(self._graph, directed=False, indices=sources, min_only=True)
        return table[self.nearest_node(points)]
