"""The calibration target as the detectors see it: ids, plane coordinates, cells and edges.

Everything is derived from a :class:`sonoptic.sim.scene.Phantom` description (frame
size, plate size, layout, materials), so another layout works too. Plane coordinates
``(u, v)`` are metres from the phantom centre, u to the right and v up as seen from the
front (the simulator's convention); corner ids are those of
:func:`sonoptic.sim.dataset.corner_table`: ``n<r><c>`` plate-grid nodes (row 0 at the
top) and ``f0..f3`` the outer frame corners (top-left, top-right, bottom-right,
bottom-left).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from sonoptic.sim.scene import Phantom

__all__ = ["TargetModel", "WATER"]

F64 = NDArray[np.float64]

#: Cell code of the water around the phantom.
WATER = "~"
_FRAME = "F"


@dataclass(frozen=True)
class TargetModel:
    """Geometry and corner bookkeeping of a phantom (see the module notes).

    The *node grid* is every intersection of the frame's and plates' edges: breaks
    along u (outer frame edge, plate edges, outer frame edge) times the same along v,
    indexed ``(i, j)`` with ``i`` from the top. Around node ``(i, j)`` lie the cells
    ``cells[i, j]`` (top-left), ``cells[i, j + 1]``, ``cells[i + 1, j]`` and
    ``cells[i + 1, j + 1]`` of :attr:`cells`, which carries a water border.
    """

    phantom: Phantom

    @cached_property
    def breaks_u(self) -> F64:
        rows, cols = self.phantom.shape
        half = self.phantom.frame_size_m / 2
        inner = cols * self.phantom.plate_size_m / 2
        return np.concatenate([[-half], np.linspace(-inner, inner, cols + 1), [half]])

    @cached_property
    def breaks_v_top_down(self) -> F64:
        rows, _ = self.phantom.shape
        half = self.phantom.frame_size_m / 2
        inner = rows * self.phantom.plate_size_m / 2
        return np.concatenate([[half], np.linspace(inner, -inner, rows + 1), [-half]])

    @cached_property
    def cells(self) -> NDArray[np.str_]:
        """Cell codes with the frame (``F``) and a water (``~``) border, top row first."""
        rows, cols = self.phantom.shape
        out = np.full((rows + 4, cols + 4), WATER, dtype="<U1")
        out[1:-1, 1:-1] = _FRAME
        for r, row in enumerate(self.phantom.layout):
            for c, ch in enumerate(row):
                out[r + 2, c + 2] = ch
        return out

    @property
    def node_shape(self) -> tuple[int, int]:
        return self.breaks_v_top_down.size, self.breaks_u.size

    def node_uv(self, i: int, j: int) -> F64:
        return np.array([self.breaks_u[j], self.breaks_v_top_down[i]])

    @cached_property
    def frame_width_m(self) -> float:
        """The narrowest frame border (outer edge to the mosaic)."""
        return float(min(self.breaks_u[1] - self.breaks_u[0],
                         self.breaks_v_top_down[0] - self.breaks_v_top_down[1]))

    def _classes(self, sonar: bool) -> dict[str, str]:
        out: dict[str, str] = {WATER: WATER, _FRAME: "M" if sonar else _FRAME}
        for m in self.phantom.materials:
            out[m.code] = ("A" if m.transmittance > 0.5 else "M") if sonar else m.code
        return out

    def _is_corner(self, i: int, j: int, cls: dict[str, str]) -> bool:
        c = self.cells
        tl, tr = cls[c[i, j]], cls[c[i, j + 1]]
        bl, br = cls[c[i + 1, j]], cls[c[i + 1, j + 1]]
        if tl == tr == bl == br:
            return False
        return not ((tl == tr and bl == br) or (tl == bl and tr == br))

    def corner_nodes(self, *, sonar: bool = False) -> list[tuple[str, int, int]]:
        """``(id, i, j)`` of every optical (or sonar) corner, ids as in ``corner_table``.

        The outer frame corners are always corners; a plate-grid node is one when the
        colours (sonar: aluminium vs acrylic) around it do not form a straight edge.
        """
        ni, nj = self.node_shape
        cls = self._classes(sonar)
        out = []
        for r in range(ni - 2):
            for c in range(nj - 2):
                if self._is_corner(r + 1, c + 1, cls):
                    out.append((f"n{r}{c}", r + 1, c + 1))
        out += [("f0", 0, 0), ("f1", 0, nj - 1), ("f2", ni - 1, nj - 1), ("f3", ni - 1, 0)]
        return out

    def corner_uv(self, ids: list[str] | None = None, *, sonar: bool = False
                  ) -> dict[str, F64]:
        """Plane coordinates of corners by id (default: every optical or sonar corner)."""
        nodes = {cid: (i, j) for cid, i, j in self.all_nodes()}
        want = ids if ids is not None else [c for c, _, _ in self.corner_nodes(sonar=sonar)]
        return {cid: self.node_uv(*nodes[cid]) for cid in want}

    def corner_xyz(self, ids: list[str]) -> F64:
        """Corners by id as 3-D points of the target's frame, ``(n, 3)`` (plane z = 0)."""
        uv = self.corner_uv(ids)
        out = np.zeros((len(ids), 3))
        for k, cid in enumerate(ids):
            out[k, :2] = uv[cid]
        return out

    def all_nodes(self) -> list[tuple[str, int, int]]:
        """``(id, i, j)`` of every plate-grid node and outer corner, corner or not."""
        ni, nj = self.node_shape
        out = [(f"n{r}{c}", r + 1, c + 1) for r in range(ni - 2) for c in range(nj - 2)]
        out += [("f0", 0, 0), ("f1", 0, nj - 1), ("f2", ni - 1, nj - 1), ("f3", ni - 1, 0)]
        return out

    def _flank(self, i: int, j: int, di: int, dj: int) -> tuple[str, str] | None:
        """The two cells flanking the grid segment from node (i, j) one step (di, dj)."""
        c = self.cells
        ni, nj = self.node_shape
        if not (0 <= i + di < ni and 0 <= j + dj < nj):
            return None
        if di == 0:
            jj = j + (1 if dj > 0 else 0)
            return str(c[i, jj]), str(c[i + 1, jj])
        ii = i + (1 if di > 0 else 0)
        return str(c[ii, j]), str(c[ii, j + 1])

    def arms(self, i: int, j: int) -> list[tuple[int, int, int, int]]:
        """Edges leaving node ``(i, j)``: ``(di, dj, i_end, j_end)`` for each grid
        direction whose two flanking cells differ; the arm runs on through further nodes
        while the same two cells flank it (a straight edge), to node ``(i_end, j_end)``."""
        out = []
        for di, dj in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            first = self._flank(i, j, di, dj)
            if first is None or first[0] == first[1]:
                continue
            ie, je = i + di, j + dj
            while self._flank(ie, je, di, dj) == first:
                ie, je = ie + di, je + dj
            out.append((di, dj, ie, je))
        return out

    def plate_centres(self) -> tuple[F64, list[str]]:
        """Plane coordinates ``(n, 2)`` and codes of sample points: every plate centre and
        the middle of each frame side."""
        rows, cols = self.phantom.shape
        bu, bv = self.breaks_u, self.breaks_v_top_down
        pts, codes = [], []
        for r in range(rows):
            for c in range(cols):
                pts.append([(bu[c + 1] + bu[c + 2]) / 2, (bv[r + 1] + bv[r + 2]) / 2])
                codes.append(self.phantom.layout[r][c])
        mu, mv = (bu[0] + bu[1]) / 2, (bv[0] + bv[1]) / 2
        for p in ([0.0, mv], [0.0, -mv], [mu, 0.0], [-mu, 0.0]):
            pts.append(p)
            codes.append(_FRAME)
        return np.asarray(pts, dtype=np.float64), codes
