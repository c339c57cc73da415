"""The block graph of a costmap, kept up to date block by block between replans.

Cost-distance at block resolution (:mod:`services.scheduler.costs` says why): the grid is cut
into square blocks ``block`` cells a side, aligned with the grid's origin; each block splits into
its 8-connected pieces of traversable cells, one graph node per piece, and two nodes are joined
when some of their cells are 8-adjacent. A node costs the midpoint of the mean and the minimum of
its block's traversable cell costs; a step costs the distance between the block centres (one
block, sqrt 2 diagonally) times the mean of the two nodes' costs, the rule of
``skimage.graph.MCP_Geometric``. Because nodes only join where cells touch, the graph has exactly
the connectivity of the full grid: no path slips through an obstacle thinner than a block, and no
cell the robot cannot reach gets a finite cost.

Between two replans the map changes near the robot only (in the demo episode 2-5 % of the known
blocks in a second), so :class:`BlockGraph` keeps every block's pieces, cost and adjacency, and
:meth:`BlockGraph.update` recomputes the blocks whose cells changed and the block pairs they
touch. A block's numbers come from its own cells alone and nodes are numbered by position
(block in raster order, then the piece's rank by its first cell), so the graph, and every
distance from it, is bit for bit the same whatever sequence of updates led to it.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

# Forward neighbour directions (row step, column step): E, S, SE, SW. Each block pair is
# stored once, at the block it is forward of.
DIRECTIONS = ((0, 1), (1, 0), (1, 1), (1, -1))
_STEP_ROW = np.array([d[0] for d in DIRECTIONS])
_STEP_COL = np.array([d[1] for d in DIRECTIONS])
_STEP_LENGTH = np.array([math.hypot(*d) for d in DIRECTIONS])  # in blocks


def max_pieces(block: int) -> int:
    """The most 8-connected pieces a ``block`` x ``block`` square can hold: cells of different
    pieces are never 8-adjacent, so each 2 x 2 tile of the square holds at most one piece."""
    return ((block + 1) // 2) ** 2


def label_pieces(fin: np.ndarray) -> np.ndarray:
    """8-connected pieces within each of ``(M, f, f)`` bool blocks, never across blocks:
    ``(M, f, f)`` uint8, 0 off, else the piece's rank (1, 2, ...) by its first cell in raster
    order, so the numbering depends on the block alone. Blocks of up to 16 cells are looked up
    in a table of every pattern."""
    M, f, _ = fin.shape
    if f * f <= 16:
        bits = np.packbits(fin.reshape(M, f * f), axis=1, bitorder="little")
        codes = bits[:, 0].astype(np.int64) | (bits[:, 1].astype(np.int64) << 8 if f > 2 else 0)
        return _piece_table(f)[codes].reshape(M, f, f)
    return _label_pieces_by_strip(fin)


@functools.lru_cache(maxsize=8)
def _pairs_inside(h: int, w: int) -> np.ndarray:
    """``(h, w, 4)`` bool: the pairs of an ``h`` x ``w`` block region (:data:`DIRECTIONS`)
    whose second block lies inside it too."""
    inside = np.ones((h, w, len(DIRECTIONS)), dtype=bool)
    inside[h - 1, :, 1:] = False  # S, SE, SW leave through the bottom
    inside[:, w - 1, [0, 2]] = False  # E, SE through the right
    inside[:, 0, 3] = False  # SW through the left
    inside.setflags(write=False)
    return inside


def prepare(block: int) -> None:
    """Build the piece table for blocks of ``block`` cells now (about a quarter of a second
    here, once per process), so that the first replan of an episode does not pay for it."""
    if block * block <= 16:
        _piece_table(int(block))


@functools.cache
def _piece_table(f: int) -> np.ndarray:
    """``(2 ** (f * f), f * f)`` uint8: :func:`label_pieces` of every f x f pattern, indexed by
    the pattern's bits in raster order (bit k: cell k traversable)."""
    codes = np.arange(2 ** (f * f), dtype=np.int64)
    fin = ((codes[:, None] >> np.arange(f * f)) & 1).astype(bool).reshape(-1, f, f)
    table = _label_pieces_by_strip(fin).reshape(-1, f * f)
    table.setflags(write=False)
    return table


def _label_pieces_by_strip(fin: np.ndarray) -> np.ndarray:
    """:func:`label_pieces` by one OpenCV labelling of all blocks."""
    M, f, _ = fin.shape
    out = np.zeros(fin.shape, dtype=np.uint8)
    n = fin.reshape(M, f * f).sum(axis=1)
    out[n == f * f] = 1
    mixed = np.flatnonzero((n > 0) & (n < f * f))
    if mixed.size == 0:
        return out
    # Blocks stacked with an empty row between neighbours: one labelling does them all, and
    # each block's labels are a contiguous range.
    strip = np.zeros((mixed.size, f + 1, f), dtype=np.uint8)
    strip[:, :f] = fin[mixed]
    _, lab = cv2.connectedComponents(strip.reshape(-1, f), connectivity=8, ltype=cv2.CV_32S)
    lab = lab.reshape(mixed.size, f + 1, f)[:, :f].reshape(mixed.size, f * f)
    big = np.iinfo(np.int32).max
    local = np.where(lab > 0, lab - np.where(lab > 0, lab, big).min(axis=1, keepdims=True) + 1, 0)
    # Rank the pieces by their first cell, whatever order OpenCV numbered them in.
    P = max_pieces(f)
    ids = np.arange(1, P + 1)
    first = np.where(local[:, None, :] == ids[None, :, None], np.arange(f * f), f * f).min(axis=2)
    rank = np.zeros((mixed.size, P + 1), dtype=np.uint8)
    order = np.argsort(first, axis=1, kind="stable")
    np.put_along_axis(rank[:, 1:], order, ids[None, :].astype(np.uint8), axis=1)
    out[mixed] = np.take_along_axis(rank, local, axis=1).reshape(mixed.size, f, f)
    return out


class BlockGraph:
    """Block graph of a ``(rows, cols)`` costmap (module docstring), updated region by region.

    ``cost`` holds the costmap in single precision, padded with ``inf`` to whole blocks; a block
    counts only once :meth:`update` has written it (``valid``).
    """

    def __init__(self, shape: tuple[int, int], block: int):
        f = int(block)
        if f < 1:
            raise ValueError(f"a block graph needs blocks of 1 cell or more, got {block}")
        rows, cols = (int(v) for v in shape)
        self.shape, self.block = (rows, cols), f
        self.R, self.C = -(-rows // f), -(-cols // f)
        self.P = max_pieces(f)
        self.cost = np.full((self.R * f, self.C * f), np.inf, dtype=np.float32)
        self.piece = np.zeros((self.R * f, self.C * f), dtype=np.uint8)
        self.block_cost = np.zeros((self.R, self.C))
        self.adjacent = np.zeros((self.R, self.C, len(DIRECTIONS), self.P, self.P), dtype=bool)
        # Per block pair: any piece pair adjacent; only the first pieces, the common case of
        # one piece a block, whose edge needs no look into ``adjacent``.
        self.linked = np.zeros((self.R, self.C, len(DIRECTIONS)), dtype=bool)
        self.simple = np.zeros((self.R, self.C, len(DIRECTIONS)), dtype=bool)
        self.valid = np.zeros((self.R, self.C), dtype=bool)
        self.pieces = np.zeros((self.R, self.C), dtype=np.uint8)  # pieces in each block
        # In-side offsets of the 8-adjacent cell pairs across a block side.
        self._near = np.array([(a, b) for a in range(f) for b in (a - 1, a, a + 1) if 0 <= b < f])

    # ------------------------------------------------------------------ updates
    def update(self, costmap: np.ndarray, r0: int, c0: int) -> int:
        """Write the costmap of cells ``[r0, r0 + h) x [c0, c0 + w)``: ``costmap`` ``(h, w)``
        float per-cell traversal cost (>= 1, ``inf`` impassable), ``r0``, ``c0`` multiples of
        the block, ``h``, ``w`` too unless the region reaches the grid's edge. Recomputes the
        blocks whose cells changed, or that were not yet written, and the block pairs they
        touch. Returns how many blocks were recomputed."""
        f = self.block
        h, w = costmap.shape
        if r0 % f or c0 % f or r0 < 0 or c0 < 0 or r0 + h > self.shape[0] or c0 + w > self.shape[1]:
            raise ValueError(f"region {(r0, c0, h, w)} is not block-aligned inside {self.shape}")
        bh, bw = -(-h // f), -(-w // f)
        if (h % f and r0 + h != self.shape[0]) or (w % f and c0 + w != self.shape[1]):
            raise ValueError(f"region {(r0, c0, h, w)} ends inside a block")
        view = self.cost[r0 : r0 + bh * f, c0 : c0 + bw * f]
        br, bc = r0 // f, c0 // f
        valid = self.valid[br : br + bh, bc : bc + bw]
        cells = np.asarray(costmap, dtype=np.float32)
        if valid.any():
            # Cells past the grid's edge stay inf, so only the grid's cells can differ.
            diff = np.zeros(view.shape, dtype=bool)
            diff[:h, :w] = cells != view[:h, :w]
            changed = diff.reshape(bh, f, bw, f).any(axis=(1, 3)) | ~valid
        else:
            changed = np.ones((bh, bw), dtype=bool)
        view[:h, :w] = cells
        bi, bj = np.nonzero(changed)
        bi, bj = bi + br, bj + bc
        if 2 * bi.size > changed.size:
            self._recompute_blocks(bi, bj, rect=(br, br + bh, bc, bc + bw))
        else:
            self._recompute_blocks(bi, bj)
        self.valid[bi, bj] = True
        mask = np.zeros((self.R, self.C), dtype=bool)
        mask[bi, bj] = True
        self._recompute_pairs(mask)
        return int(bi.size)

    def _recompute_blocks(
        self, bi: np.ndarray, bj: np.ndarray, rect: tuple[int, int, int, int] | None = None
    ) -> None:
        """Cost, pieces and piece count of the blocks ``(bi, bj)``, or of every block of
        ``rect`` ``(i0, i1, j0, j1)`` (then ``bi``, ``bj`` unused): slices instead of a gather
        when most of a region changed. Both give a block the same numbers: counts and minima
        are exact, and a block's sum of single-precision costs (>= 1, finite ones bounded far
        below 2 ** 25) is exact in double precision in any order."""
        f = self.block
        if rect is None:
            cells = self.cost.reshape(self.R, f, self.C, f)[bi, :, bj, :].reshape(-1, f * f)
            fin = np.isfinite(cells)
            count = fin.sum(axis=1)
            total = np.where(fin, cells, 0.0).sum(axis=1, dtype=np.float64)
            low = cells.min(axis=1).astype(np.float64)
        else:
            # Over the f x f cell offsets, each a vector over all blocks: numpy is slow at
            # reducing many short axes.
            i0, i1, j0, j1 = rect
            h, w = i1 - i0, j1 - j0
            sub = self.cost[i0 * f : i1 * f, j0 * f : j1 * f].reshape(h, f, w, f)
            count = np.zeros(h * w, dtype=np.int64)
            total = np.zeros(h * w)
            low = np.full(h * w, np.inf)
            fin = np.empty((h * w, f * f), dtype=bool)
            for k in range(f):
                for m in range(f):
                    c = sub[:, k, :, m].reshape(-1)
                    ok = np.isfinite(c)
                    fin[:, k * f + m] = ok
                    count += ok
                    total += np.where(ok, c, 0.0)
                    np.minimum(low, c, out=low)
        # The midpoint of mean and minimum: a path crossing a block keeps to its cheaper cells
        # but not always the cheapest. On the benchmark house the mean alone overestimated
        # path costs by a median 10 %, the minimum underestimated them by 9 %, the midpoint by
        # 1 %. All pieces of a block share its value.
        mean = total / np.maximum(count, 1)
        block_cost = np.where(count > 0, 0.5 * (mean + low), 0.0)
        pieces = label_pieces(fin.reshape(-1, f, f)).reshape(-1, f * f)
        n_pieces = pieces.max(axis=1, initial=0)
        if rect is None:
            self.block_cost[bi, bj] = block_cost
            self.pieces[bi, bj] = n_pieces
            self.piece.reshape(self.R, f, self.C, f)[bi, :, bj, :] = pieces.reshape(-1, f, f)
        else:
            self.block_cost[i0:i1, j0:j1] = block_cost.reshape(h, w)
            self.pieces[i0:i1, j0:j1] = n_pieces.reshape(h, w)
            out = self.piece[i0 * f : i1 * f, j0 * f : j1 * f].reshape(h, f, w, f)
            for k in range(f):
                for m in range(f):
                    out[:, k, :, m] = pieces[:, k * f + m].reshape(h, w)

    def _recompute_pairs(self, changed: np.ndarray) -> None:
        """Adjacency of the block pairs around the blocks in ``changed`` ``(R, C)`` bool: every
        pair within the bounding box of the changed blocks grown by one block (the pairs that
        did not change come out as they were)."""
        f, R, C, P = self.block, self.R, self.C, self.P
        rows, cols = np.nonzero(changed.any(axis=1))[0], np.nonzero(changed.any(axis=0))[0]
        if rows.size == 0:
            return
        i0, i1 = max(int(rows[0]) - 1, 0), min(int(rows[-1]) + 2, R)
        j0, j1 = max(int(cols[0]) - 1, 0), min(int(cols[-1]) + 2, C)
        pm = self.piece[i0 * f : i1 * f, j0 * f : j1 * f]
        h, w = i1 - i0, j1 - j0
        # Per direction: the pieces along each block's side of the boundary, (h, w, cells):
        # side a of a block, side b of the block it is paired with.
        near = self._near
        sides = [
            (
                pm[:, f - 1 :: f].reshape(h, f, w).transpose(0, 2, 1)[..., near[:, 0]],
                pm[:, 0::f].reshape(h, f, w).transpose(0, 2, 1)[..., near[:, 1]],
            ),
            (
                pm[f - 1 :: f, :].reshape(h, w, f)[..., near[:, 0]],
                pm[0::f, :].reshape(h, w, f)[..., near[:, 1]],
            ),
            (pm[f - 1 :: f, f - 1 :: f][..., None], pm[0::f, 0::f][..., None]),
            (pm[f - 1 :: f, 0::f][..., None], pm[0::f, f - 1 :: f][..., None]),
        ]
        pieces = self.pieces[i0:i1, j0:j1]
        for d, ((di, dj), (side_a, side_b)) in enumerate(zip(DIRECTIONS, sides)):
            a = (slice(0, h - di), slice(max(-dj, 0), w - max(dj, 0)))
            b = (slice(di, h), slice(max(dj, 0), w - max(-dj, 0)))
            if a[0].start >= a[0].stop or a[1].start >= a[1].stop:
                continue
            na, nb = side_a[a], side_b[b]
            ok = (na > 0) & (nb > 0)
            grid = (slice(i0 + a[0].start, i0 + a[0].stop), slice(j0 + a[1].start, j0 + a[1].stop))
            adjacent = self.adjacent[grid[0], grid[1], d]  # views into the graph's arrays
            linked, simple = self.linked[grid[0], grid[1], d], self.simple[grid[0], grid[1], d]
            # Pairs of one-piece blocks, most of them, have one possible edge: (0, 0). A pair
            # whose matrix may hold more (it did, or it may now) is cleared and scattered whole.
            multi = (pieces[a] > 1) | (pieces[b] > 1)
            adjacent[multi | (linked & ~simple)] = False
            touch = ok.any(axis=-1) & ~multi
            adjacent[..., 0, 0] = np.where(multi, False, touch)
            new_linked, new_simple = touch.copy(), touch.copy()
            mr, mc = np.nonzero(multi)
            if mr.size:
                k, m = np.nonzero(ok[mr, mc])
                r, c = mr[k], mc[k]
                adjacent[r, c, na[r, c, m] - 1, nb[r, c, m] - 1] = True
                pairs = adjacent[mr, mc].reshape(mr.size, P * P)
                n = pairs.sum(axis=1)
                new_linked[mr, mc] = n > 0
                new_simple[mr, mc] = (n == 1) & pairs[:, 0]
            linked[...] = new_linked
            simple[...] = new_simple

    # ------------------------------------------------------------------ queries
    def distances(
        self, blocks: tuple[int, int, int, int], start_rc: tuple[int, int], resolution_m: float
    ) -> np.ndarray:
        """Path cost from ``start_rc`` to every node of the blocks ``[i0, i1) x [j0, j1)``
        (all written), over those blocks alone: ``(h * w * P,)`` float64 in metres-like units
        (cost * resolution), ``inf`` where unreachable, indexed by the node's place in the
        blocks ``((i - i0) * w + (j - j0)) * P + piece - 1`` (:meth:`cell_costs` spreads it
        over cells)."""
        i0, i1, j0, j1 = blocks
        if not self.valid[i0:i1, j0:j1].all():
            raise ValueError(f"blocks {blocks} are not all written")
        f, P = self.block, self.P
        h, w = i1 - i0, j1 - j0
        r, c = start_rc
        if not (i0 * f <= r < i1 * f and j0 * f <= c < j1 * f):
            raise ValueError(f"start cell {start_rc} lies outside blocks {blocks}")
        piece = int(self.piece[r, c])
        if piece == 0:
            raise ValueError(f"start cell {start_rc} is not traversable in the written graph")
        start = ((r // f - i0) * w + c // f - j0) * P + piece - 1
        inside = _pairs_inside(h, w)
        simple = self.simple[i0:i1, j0:j1] & inside
        si, sj, sd = np.nonzero(simple)
        ci, cj, cd = np.nonzero((self.linked[i0:i1, j0:j1] & inside) ^ simple)
        k, pa, pb = np.nonzero(self.adjacent[ci + i0, cj + j0, cd])
        ii, jj, dd = (
            np.concatenate([si, ci[k]]),
            np.concatenate([sj, cj[k]]),
            np.concatenate([sd, cd[k]]),
        )
        zeros = np.zeros(si.size, dtype=np.int64)
        a_block = ii * w + jj
        b_block = a_block + _STEP_ROW[dd] * w + _STEP_COL[dd]
        src = a_block * P + np.concatenate([zeros, pa])
        dst = b_block * P + np.concatenate([zeros, pb])
        cost = self.block_cost[i0:i1, j0:j1].reshape(-1)
        weight = (f * 0.5 * resolution_m) * _STEP_LENGTH[dd] * (cost[a_block] + cost[b_block])
        # Only the nodes with an edge (and the start) enter the search, numbered compactly:
        # the blocks hold far more possible nodes than pieces, most blocks being one piece.
        n = h * w * P
        used = np.zeros(n, dtype=np.int32)
        used[src] = 1
        used[dst] = 1
        used[start] = 1
        compact = np.cumsum(used, dtype=np.int32) - 1
        m = int(compact[-1]) + 1
        # CSR by hand: sorting the edges once is cheaper than scipy's general conversion.
        a, b = compact[src], compact[dst]
        order = np.argsort(a, kind="stable")
        indptr = np.zeros(m + 1, dtype=np.int32)
        np.cumsum(np.bincount(a, minlength=m), out=indptr[1:])
        graph = sparse.csr_matrix((weight[order], b[order], indptr), shape=(m, m))
        found = csgraph.dijkstra(graph, directed=False, indices=int(compact[start]))
        dist = np.full(n, np.inf)
        keep = used > 0
        dist[keep] = found[compact[keep]]
        return dist

    def cell_costs(
        self, dist: np.ndarray, blocks: tuple[int, int, int, int], window: tuple[int, int, int, int]
    ) -> np.ndarray:
        """Node distances of ``blocks`` (:meth:`distances`) spread over the cells
        ``[r0, r1) x [c0, c1)`` inside them: ``(r1 - r0, c1 - c0)`` float64, ``inf`` where a
        cell is not traversable."""
        i0, _, j0, j1 = blocks
        r0, r1, c0, c1 = window
        piece = self.piece[r0:r1, c0:c1]
        f, P, w = self.block, self.P, j1 - j0
        row_part = ((np.arange(r0, r1, dtype=np.int32) // f - i0) * (w * P))[:, None]
        col_part = ((np.arange(c0, c1, dtype=np.int32) // f - j0) * P - 1)[None, :]
        node = row_part + col_part + piece
        return np.where(piece > 0, dist[node], np.inf)
