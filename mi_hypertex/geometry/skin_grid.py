"""A uniform grid over the texel prisms of a skin, stored by blocks, built and queried in Dr.Jit.

Each prism is cut into height slabs about one cell thick; every slab's bounding box (of
its six corners, which contain it: see :mod:`.skin`) is binned into the cells it
overlaps, less the cells its hull misses along one of four separating axes: the face
normal (both sides) and, per edge, the axis perpendicular to the edge and to the mean
of its two vertex normals (the outer side; its bound is raised by 1e-3 of the corners'
spread for the barycentric tolerance).  Cells are about 0.4 mean edge long, larger for
prisms taller than :data:`TALL` edges (cube root of the height), so a cell holds a
bounded number of prism pieces however fine the mesh.

The slabs' candidate cells are expanded :data:`CHUNK` at a time and culled at once, so
only the kept entries take memory and count against :data:`MAX_ENTRIES` (a
100k-triangle skin no longer outgrows it).  Cells are stored by blocks of
8³ (:data:`BLOCK_BITS`): a dense table over the box gives each occupied block its ordinal
(or :data:`EMPTY`), the blocks are numbered along a Z-order curve and each holds its 512
cells' slots in a row (along a Z-order curve, :data:`ZORDER_SLOTS`), so a cell's slot
is block ordinal · 512 + its place in the block:
no hash collisions (a query visits its own cell's prisms only) and neighbouring cells,
their entries and (Z-ordered, :mod:`.skin`) faces lie near each other in memory, which
a coherent stream of queries (a render) reads a cache line after the next.  Only
occupied blocks hold slots; the block table costs 4 bytes per 8³ cells of the box (at
most :data:`MAX_BLOCKS` of them, else the cell grows).  Each cell lists its faces
first by how many of its 8 octant centres each prism holds, then deepest at its
centre (:data:`VOTES`), ties by face index: one 64-bit integer sort (slot | rank |
face), deterministic; ``bucket_start`` holds each slot's first entry, the next word its
end, and ``hints`` per slot 8 nibbles, one per octant: the place in the bucket of the
prism deepest at the octant's centre, which the query tries first (it stops at the
first prism that holds its point deeply: :meth:`.skin.Skin._scan`; the hint lifts
the first candidate's hit rate from 57 % to 76 % of the points in a 100k-triangle
torus' skin, 69 % to 83 % on a 1k one).  Origin, cell size, block-table dimensions and box are opaque
JIT variables, so a rebuilt grid (a new ``span``) does not recompile the kernels that
read it.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..numerics import owned

#: Upper bound on the face references the grid may hold (cells grow past it).
MAX_ENTRIES = 1 << 24

#: Upper bound on the candidate cells of all slab boxes (before the cull), the build's
#: work: they are expanded :data:`CHUNK` at a time, so only the kept entries take memory.
PRE_CULL_WORK = 1 << 28

#: Candidate cells expanded per build kernel.
CHUNK = 1 << 22

#: First cell size tried, in mean edge lengths of H (times the tall-prism factor, see
#: :data:`TALL`).  Smaller cells mean fewer candidate prisms per query and more
#: entries: 0.4 halved the render time of the cotton torus against 1.0 (issue 17 §1);
#: the cell grows while the entries exceed the budget below.
CELL_FACTOR = 0.4

#: Prisms taller than this many mean edges get larger cells (:class:`PrismGrid`): on
#: the cotton torus (h_top = 5.2 edges) cells of 0.55 edge answer as fast as 0.4 with
#: half the entries, on a 100k-triangle torus (7.5 edges) 0.7 as fast as 0.4 with a
#: third (issue 17 §1).
TALL = 2.0

#: Entries (after the hull cull) allowed per face before the cell grows.
ENTRIES_PER_FACE = 1024

#: A block holds 2^BLOCK_BITS cells along each axis (8³ = 512 slots of 4 bytes).
BLOCK_BITS = 3

#: Most blocks of the box's dense block table (4 bytes each); beyond, the cell grows.
MAX_BLOCKS = 1 << 22

#: Most cell slots (4 bytes each, 512 a block: occupied blocks only); beyond, the cell
#: grows (fewer, fuller blocks).  A surface through a block fills at least one layer of
#: its cells, so slots stay near the entries' count (245k slots for 645k entries on the
#: cotton torus, 2.9M for 8.2M on a 100k-triangle torus).
MAX_SLOTS = 1 << 25

#: Bucket order: 8 ranks a cell's prisms first by how many of its 8 octant centres each
#: holds (about the share of the cell it covers, so the likeliest prism of a query point
#: is tried first), then by depth at the cell's centre; 0 by the centre's depth alone.
#: Only the order changes (the scan stops at the first prism holding its point deeply,
#: which is unique): W is the same.
VOTES = 8

#: Cells in a block along a Z-order curve (else x fastest, then y, z), so that queries
#: near in space read neighbouring slot records (and bucket entries): a 100k-triangle
#: torus' skin has ~2 cells per point of a 2²⁰-point query, so a Z-ordered stream meets
#: a new cell at almost every point.  100k torus, Z-ordered points in the prisms:
#: 61.3 → 57.5 ns per sample (one process, alternating, medians of 9; random order and
#: 1k / 9k within the noise).  Only the layout changes: W identical.
ZORDER_SLOTS = True

#: Block-table value of a block that holds no prism.
EMPTY = 0xFFFFFFFF

#: Faces stored in each cell's slot record besides its bucket start and octant hints
#: (:attr:`PrismGrid.slots`, INLINE + 2 words a slot): the bucket's first INLINE
#: entries, so a query whose octant hints at one of them (90 % of the queries in a 100k
#: torus' skin, 96 % in a 1k one) reads its face id from the slot (block table → slot
#: record → face record) and the entries array only on the fallback; 0: separate
#: ``bucket_start`` and ``hints`` arrays, the first face read from the entries (one
#: dependent read more).  Torus, 2²⁰ points in the prisms, CPU ns per sample, one process,
#: toggled, medians (issue 17 §1, eighth round): 100k triangles 125 → 122 random order,
#: 67 → 62 Z-order (other runs 117 → 106, 129 → 124; Z 72 → 64, 60 → 61); 1k and 9k
#: within the noise; the slots take 16 bytes instead of 8.  INLINE + 2 must be a power
#: of 2 (one packet gather).
INLINE = 2


class PrismGrid:
    """Cells → lists of prism (face) indices; :meth:`cell_range` for the query loop."""

    def __init__(self, faces, h_top: float, lo: np.ndarray, hi: np.ndarray,
                 edge: float, depth=None):
        """``faces``: the skin's Dr.Jit face arrays (a, e1, e2, na, d1, d2, width F);
        prisms span heights [0, ``h_top``]; [``lo``, ``hi``]: a box holding every prism
        (numpy); ``edge``: the mean edge length of H (the first cell size tried);
        ``depth(points, faces)``: how deep each point lies in each face's prism (larger
        is deeper), which orders each bucket, deepest at its cell's centre first (a
        query that stops at the first prism holding it deeply then mostly stops at
        the first candidate); None keeps the faces in any order."""
        self._depth = depth
        self.zorder = ZORDER_SLOTS      # the cells' order in a block (:func:`_in_block`)
        extent = np.maximum(hi - lo, 1e-9)
        # tall prisms (h_top over TALL edges) pass through h_top/cell cells each: the
        # cell grows as the cube root of their height, which bounds the entries per face
        tall = max(1.0, h_top / (TALL * float(edge))) ** (1.0 / 3.0)
        # at most 2^20 cells along an axis keeps the integer cell coordinates exact
        cell = max(CELL_FACTOR * tall * float(edge), float(np.max(extent)) * 2.0 ** -20)
        while (built := self._build(faces, h_top, lo, cell)) is None:
            cell *= 1.5
        self.cell = cell                                    # cell edge (host)
        self.entries, self._start, self.max_count, self.blocks, dims, \
            self._hints, self.slots = built
        self.inline = INLINE            # faces a slot record holds (0: no records)
        self.origin = dr.opaque(mi.Point3f, [float(x) for x in lo])  # grid corner
        self.inv_cell = dr.opaque(mi.Float, 1.0 / cell)
        self.dims = dr.opaque(mi.Vector3i, [int(x) for x in dims])   # blocks per axis
        self.box = (dr.opaque(mi.Point3f, [float(x) for x in lo]),
                    dr.opaque(mi.Point3f, [float(x) for x in hi]))

    def _build(self, faces, h_top, lo, cell):
        """(entries, bucket_start, max_count, block table, its dimensions), or None
        when the cell is too small for the budgets (the caller grows it)."""
        nf = dr.width(faces[0])
        n_slabs = max(int(np.ceil(h_top / cell)), 1)        # height pieces per prism
        origin = dr.opaque(mi.Point3f, [float(x) for x in lo])
        cell_j = dr.opaque(mi.Float, cell)
        slabs = _slabs(faces, h_top, n_slabs, origin, cell_j)
        count = mi.UInt32(slabs["n"].x * slabs["n"].y * slabs["n"].z)
        # (a float sum first: a 32-bit integer sum could wrap for far too small cells)
        if float(dr.sum(mi.Float(count))[0]) > PRE_CULL_WORK:
            return None
        budget = min(MAX_ENTRIES, ENTRIES_PER_FACE * nf)
        # the candidate cells of the slabs' boxes are expanded and culled in chunks of
        # whole items (slabs) of at most CHUNK candidates: only the kept entries count
        # against the budget, however loose the boxes
        counts = np.array(count, dtype=np.int64)
        ends = np.cumsum(counts)
        cells, owners, depths, octants, kept = [], [], [], [], 0
        first = 0
        while first < len(counts):
            base = int(ends[first - 1]) if first else 0
            last = max(int(np.searchsorted(ends, base + CHUNK, side="right")), first + 1)
            ijk, face, centre = _chunk(slabs, count, first, last, n_slabs, origin,
                                       cell_j)
            kept += dr.width(face)
            if kept > budget:
                return None
            depth, octant = self._order(centre, face, cell)
            cells.append(np.array(ijk, dtype=np.int64).reshape(3, -1).T)
            owners.append(np.array(face))
            depths.append(depth)
            octants.append(octant)
            first = last
        ijk, face, depth, octant = (np.concatenate(x)
                                    for x in (cells, owners, depths, octants))
        # queries clip to the box, so no cell below 0 is ever asked for (the slabs'
        # rounding slack can reach one)
        keep = np.all(ijk >= 0, axis=1)
        ijk, face, depth, octant = ijk[keep], face[keep], depth[keep], octant[keep]
        kept = len(face)
        dims = (ijk.max(axis=0) >> BLOCK_BITS) + 1 if kept else np.ones(3, np.int64)
        if int(np.prod(dims)) > MAX_BLOCKS:
            return None
        # occupied blocks numbered along a Z-order curve, each 512 slots in a row
        block = ijk >> BLOCK_BITS
        flat = _block_index(block[:, 0], block[:, 1], block[:, 2], dims)
        used, inverse = np.unique(flat, return_inverse=True)
        order = np.argsort(morton_codes(np.stack(np.unravel_index(used, dims[::-1])[::-1], 1)),
                           kind="stable")
        ordinal = np.empty(len(used), np.int64)
        ordinal[order] = np.arange(len(used))
        table = np.full(int(np.prod(dims)), EMPTY, dtype=np.uint32)
        table[used] = ordinal
        slot = (ordinal[inverse.ravel()] << (3 * BLOCK_BITS)) \
            + _in_block(ijk[:, 0], ijk[:, 1], ijk[:, 2], self.zorder)
        size = max(len(used), 1) << (3 * BLOCK_BITS)
        if size > MAX_SLOTS:
            return None
        # sorted into the slots: by slot, in each deepest first (depth quantized), then
        # by face: one 64-bit key (slot | depth rank | face), one integer sort,
        # deterministic
        face_bits = max(int(nf - 1).bit_length(), 1)
        depth_bits = 64 - (size - 1).bit_length() - face_bits
        if depth_bits < 8:      # (not with MAX_SLOTS = 2^25: 25 + 24 bits at most)
            return None         # a larger cell: fewer entries, a smaller table
        levels = (1 << max(min(depth_bits, 20), 0)) - 1
        rank = np.rint((1.0 - depth / (VOTES + 1.0)) * levels).astype(np.uint64)
        key = ((slot.astype(np.uint64) << np.uint64(depth_bits + face_bits))
               | (rank << np.uint64(face_bits)) | face.astype(np.uint64))
        perm = np.argsort(key, kind="stable")               # (keys are distinct)
        counts = np.bincount(slot, minlength=size)
        start = np.zeros(size + 1, dtype=np.uint32)          # [size]: the end of the last
        np.cumsum(counts, out=start[1:])
        face, slot, octant = face[perm], slot[perm], octant[perm]
        hints = _hints(slot, octant, start, size)
        entries = owned(mi.UInt32, face if kept else np.zeros(1, dtype=np.uint32))
        blocks = owned(mi.UInt32, table)
        max_count = int(counts.max()) if kept else 0
        if INLINE:  # the slot records hold the starts and hints
            slots = owned(mi.UInt32, _slot_records(start, hints, face if kept else face[:0],
                                                   counts, INLINE))
            return entries, None, max_count, blocks, dims, None, slots
        return (entries, owned(mi.UInt32, start), max_count, blocks, dims,
                owned(mi.UInt32, hints), None)

    def _record_words(self, k, drop_last=False):
        """Word k of every slot record (:data:`INLINE`), less the closing record (its
        start only) where ``drop_last``."""
        width = self.inline + 2
        count = dr.width(self.slots) // width - int(drop_last)
        return dr.gather(mi.UInt32, self.slots, dr.arange(mi.UInt32, count) * width + k)

    @property
    def bucket_start(self):
        """Each slot's first entry, then the end of the last (width slots + 1)."""
        return self._record_words(0) if self.inline else self._start

    @property
    def hints(self):
        """Per slot the 8 octant nibbles (:func:`_hints`)."""
        return self._record_words(1, drop_last=True) if self.inline else self._hints

    @hints.setter
    def hints(self, value):
        if self.inline:
            raise AttributeError("the hints live in the slot records (INLINE)")
        self._hints = value

    def _order(self, centre, face, cell):
        """(order key, octant depths) of entries (cell centre, face), numpy.  The key,
        larger first, in [0, VOTES + 1): the number of the cell's 8 octant centres the
        face's prism holds (depth ≥ 0) where :data:`VOTES`, plus its depth at the
        cell's centre mapped into [0, 1) (the tie-break).  The depths at the octant
        centres (N, 8), float16, choose each octant's first candidate (:func:`_hints`):
        octant k is the one whose centre is offset by +cell/4 along the axes of k's set
        bits (x = bit 0), −cell/4 along the others."""
        n = dr.width(face)
        if self._depth is None or not n:
            return np.zeros(n), np.zeros((n, 8), np.float16)

        def unit(points):
            d = np.nan_to_num(np.array(self._depth(points, face)), nan=-1.0)
            return np.clip(d, -1.0, 1.0 / 3.0)

        key = (unit(centre) + 1.0) * (0.75 * 0.999)       # [0, 0.999]
        q = 0.25 * cell
        octant = np.empty((n, 8), np.float16)
        for k in range(8):
            off = [q if (k >> j) & 1 else -q for j in range(3)]
            octant[:, k] = unit(centre + mi.Vector3f(*off))
            if VOTES:
                key += octant[:, k] >= 0.0
        return key, octant

    def cell_range(self, p, active=True):
        """(start, end) into :attr:`entries` of ``p``'s cell; empty outside the grid's
        box."""
        return self.cell_query(p, active)[:2]

    def cell_query(self, p, active=True):
        """(start, end, first[, face]): ``p``'s cell's range of :attr:`entries` (empty
        outside the grid's box) and the place in it (0 ≤ first < end − start where not
        empty) of the candidate to try first, the one deepest at the centre of ``p``'s
        octant of the cell (:attr:`hints`); with :data:`INLINE` also that candidate's
        face where first < INLINE (read from the slot record: one gather of the record
        and one of the next record's start, no read of :attr:`entries`)."""
        lo, hi = self.box
        inside = mi.Bool(active) & dr.all((p >= lo) & (p <= hi))
        t = (dr.clip(p, lo, hi) - self.origin) * self.inv_cell
        cell = dr.floor(t)
        ijk = mi.Vector3i(cell)
        start, end, slot, ok = self._slot(ijk, inside, starts=not self.inline)
        upper = (t - cell) >= 0.5
        # octant k = x | 2y | 4z (its upper halves), its nibble at bit 4k
        shift = (dr.select(upper.x, mi.UInt32(4), 0) + dr.select(upper.y, mi.UInt32(8), 0)
                 + dr.select(upper.z, mi.UInt32(16), 0))
        if not self.inline:
            word = dr.gather(mi.UInt32, self.hints, slot, ok)
            return start, end, (word >> shift) & 15
        width = self.inline + 2
        rec = dr.gather(mi.ArrayXu, self.slots, slot, ok, shape=(width, dr.width(slot)))
        end = dr.gather(mi.UInt32, self.slots, (slot + 1) * width, ok)
        first = (rec[1] >> shift) & 15
        face = rec[2]
        for j in range(1, self.inline):
            face = dr.select(first == j, rec[2 + j], face)
        return rec[0], dr.select(ok, end, rec[0]), first, face

    def ijk_range(self, ijk, active=True):
        """(start, end) into :attr:`entries` of the cells of integer coordinates
        ``ijk`` (mi.Vector3i; empty where not ``active``, outside the block table or in
        an empty block): the block table, then two neighbouring words of
        :attr:`bucket_start`."""
        return self._slot(ijk, active)[:2]

    def _slot(self, ijk, active, starts=True):
        """(start, end, slot, occupied block) of cells ``ijk`` (``starts``: else no
        bucket_start read, start = end = None)."""
        block = ijk >> BLOCK_BITS
        active = mi.Bool(active) & dr.all((ijk >= 0) & (block < self.dims))
        b = mi.UInt32(_block_index(block.x, block.y, block.z, self.dims))
        ordinal = dr.gather(mi.UInt32, self.blocks, b, active)
        active &= ordinal != EMPTY
        slot = (ordinal << (3 * BLOCK_BITS)) | mi.UInt32(_in_block(ijk.x, ijk.y, ijk.z,
                                                                   self.zorder))
        if not starts:
            return None, None, slot, active
        if self.inline:
            width = self.inline + 2
            start = dr.gather(mi.UInt32, self.slots, slot * width, active)
            end = dr.gather(mi.UInt32, self.slots, (slot + 1) * width, active)
        else:
            start = dr.gather(mi.UInt32, self._start, slot, active)
            end = dr.gather(mi.UInt32, self._start, slot + 1, active)
        return start, dr.select(active, end, start), slot, active

    def stats(self) -> dict:
        counts = np.diff(np.array(self.bucket_start))
        nonempty = counts[counts > 0]
        return {"buckets": len(counts), "blocks": int(dr.width(self.blocks)),
                "cell": self.cell,
                "entries": int(dr.width(self.entries)), "max_per_cell": self.max_count,
                "mean_per_nonempty_cell": float(nonempty.mean()) if len(nonempty) else 0.0}


def _hints(slot, octant, start, size):
    """Per slot a 32-bit word of 8 nibbles: for octant k (bits 4k..4k+3) the place in
    the slot's sorted bucket (capped at 15) of its entry deepest at the octant's centre
    (first on ties).  ``slot``, ``octant`` (N, 8): the entries in bucket order."""
    words = np.zeros(size, dtype=np.uint32)
    if not len(slot):
        return words
    place = np.arange(len(slot)) - start[slot].astype(np.int64)
    first = np.unique(slot, return_index=True)[1]          # each bucket's first entry
    occupied = slot[first]
    for k in range(8):
        d = octant[:, k].astype(np.float32)
        best = np.maximum.reduceat(d, first)               # per bucket (sorted runs)
        # the first entry of each bucket reaching its best: the smallest place among
        # those equal to it
        is_best = d == np.repeat(best, np.diff(np.append(first, len(slot))))
        cand = np.where(is_best, place, np.iinfo(np.int64).max)
        pick = np.minimum.reduceat(cand, first)
        words[occupied] |= (np.minimum(pick, 15).astype(np.uint32) << np.uint32(4 * k))
    return words


def _slot_records(start, hints, face, counts, inline):
    """Per slot (and one past the last) ``inline`` + 2 words: [bucket start, octant
    hints, the bucket's first ``inline`` faces (repeating its last one where shorter;
    0 where empty)]; the record after a slot's starts with its end."""
    size = len(hints)
    width = inline + 2
    out = np.zeros((size + 1, width), dtype=np.uint32)
    out[:, 0] = start
    out[:size, 1] = hints
    if len(face):
        for j in range(inline):
            at = start[:size].astype(np.int64) + np.minimum(j, np.maximum(counts, 1) - 1)
            out[:size, 2 + j] = np.where(counts > 0, face[np.minimum(at, len(face) - 1)], 0)
    return out.ravel()


def _slabs(faces, h_top, n_slabs, origin, cell):
    """Per item (face-major: item = face·n_slabs + slab) the slab's cell box [i0, i0 +
    n) and its separating axes: along the face normal the extent [smin, smax] of its
    six corners, along each edge's outward axis their largest value ``top`` (grown by a
    margin for the barycentric tolerance and rounding)."""
    a, e1, e2, na, d1, d2 = faces
    nf = dr.width(a)
    slabs = dr.opaque(mi.UInt32, n_slabs)
    dh = dr.opaque(mi.Float, h_top / n_slabs)
    item = dr.arange(mi.UInt32, nf * n_slabs)
    face = item // slabs
    s = mi.Float(item % slabs)
    h0, h1 = s * dh, (s + 1.0) * dh
    base = dr.gather(mi.Point3f, a, face)
    normal = dr.gather(mi.Vector3f, na, face)
    ea, eb = dr.gather(mi.Vector3f, e1, face), dr.gather(mi.Vector3f, e2, face)
    verts = ((base, normal), (base + ea, normal + dr.gather(mi.Vector3f, d1, face)),
             (base + eb, normal + dr.gather(mi.Vector3f, d2, face)))
    corners = [dr.fma(n, h, p) for p, n in verts for h in (h0, h1)]
    bmin, bmax = corners[0], corners[0]
    for x in corners[1:]:
        bmin, bmax = dr.minimum(bmin, x), dr.maximum(bmax, x)
    # a slack of 1e-4 cell on either side covers rounding in the corners
    i0 = mi.Vector3i(dr.floor((bmin - origin) / cell - 1e-4))
    n = mi.Vector3i(dr.floor((bmax - origin) / cell + 1e-4)) - i0 + 1
    # the face normal: a separating axis of the slab's hull (both sides)
    fn = dr.normalize(dr.cross(ea, eb))
    smin = smax = dr.dot(fn, corners[0])
    for x in corners[1:]:
        smin, smax = dr.minimum(smin, dr.dot(fn, x)), dr.maximum(smax, dr.dot(fn, x))
    out = {"i0": i0, "n": n, "fn": fn, "smin": smin, "smax": smax, "face": face}
    # each edge (i, j): the axis ⟂ to it and to nᵢ + nⱼ, pointing away from the third
    # vertex; the hull of the six corners lies below their largest value on it.  A
    # point counts as inside down to a barycentric −BARY_TOL (a fraction of the height
    # over that edge), so the bound is raised by 1e-3 of the corners' spread on the axis
    for k in range(3):
        (pi, ni), (pj, nj), (pk, _) = verts[(k + 1) % 3], verts[(k + 2) % 3], verts[k]
        m = dr.cross(pj - pi, ni + nj)
        m = dr.select(dr.dot(m, pk - pi) > 0, -m, m)
        m = m * dr.rsqrt(dr.maximum(dr.squared_norm(m), 1e-30))
        lo_k = hi_k = dr.dot(m, corners[0])
        for x in corners[1:]:
            lo_k, hi_k = dr.minimum(lo_k, dr.dot(m, x)), dr.maximum(hi_k, dr.dot(m, x))
        out[f"m{k}"] = m
        out[f"top{k}"] = hi_k + 1e-3 * (hi_k - lo_k) + 1e-4 * cell
    dr.eval(*out.values())
    return out


def _chunk(slabs, count, first, last, n_slabs, origin, cell):
    """The kept (cell coordinates, face, cell centre) entries of items [first, last): every cell of each
    slab's box, less those a separating axis of the slab's hull misses, and a face kept
    once per cell (only its lowest slab that covers the cell)."""
    width = last - first
    item = dr.arange(mi.UInt32, width) + dr.opaque(mi.UInt32, first)
    cnt = dr.gather(mi.UInt32, count, item)
    offset = dr.prefix_sum(cnt)                           # exclusive
    total = int(dr.sum(cnt)[0])
    if total == 0:
        return dr.zeros(mi.Vector3i, 0), dr.zeros(mi.UInt32, 0), dr.zeros(mi.Point3f, 0)
    # owner item of every candidate: a 1 where each item's run starts, summed up
    marks = dr.zeros(mi.UInt32, total)
    # (every item has a candidate: n ≥ 1 on every axis, so the offsets are distinct)
    dr.scatter(marks, mi.UInt32(1), offset, active=item > dr.opaque(mi.UInt32, first))
    local_owner = dr.prefix_reduce(dr.ReduceOp.Add, marks, exclusive=False)
    owner = local_owner + dr.opaque(mi.UInt32, first)
    local = mi.Int32(dr.arange(mi.UInt32, total) - dr.gather(mi.UInt32, offset, local_owner))
    i0, n = slabs["i0"], slabs["n"]
    o0 = dr.gather(mi.Vector3i, i0, owner)
    # ≥ 1 even in the masked tail lanes of a packet, which integer division would trap
    on = dr.maximum(dr.gather(mi.Vector3i, n, owner), 1)
    ijk = mi.Vector3i(o0.x + local % on.x, o0.y + (local // on.x) % on.y,
                      o0.z + local // (on.x * on.y))
    centre = origin + (mi.Vector3f(ijk) + 0.5) * cell

    def axis(m):
        """(centre·m, half the cell's extent on m) for the owner's axis m."""
        m = dr.gather(mi.Vector3f, m, owner)
        return (dr.dot(m, centre),
                0.5 * cell * (dr.abs(m.x) + dr.abs(m.y) + dr.abs(m.z)) * (1 + 1e-4))

    # the axes belong to the face: the same for the owner slab and the one below it
    c_n, r_n = axis(slabs["fn"])
    sides = [axis(slabs[f"m{k}"]) for k in range(3)]

    def covers(it, valid):
        """Does slab ``it`` (of the same face) keep this cell?"""
        lo_i = dr.gather(mi.Vector3i, i0, it, valid)
        hi_i = lo_i + dr.gather(mi.Vector3i, n, it, valid) - 1
        ok = (valid & dr.all((ijk >= lo_i) & (ijk <= hi_i))
              & (c_n + r_n >= dr.gather(mi.Float, slabs["smin"], it, valid))
              & (c_n - r_n <= dr.gather(mi.Float, slabs["smax"], it, valid)))
        for k, (c_k, r_k) in enumerate(sides):
            ok &= c_k - r_k <= dr.gather(mi.Float, slabs[f"top{k}"], it, valid)
        return ok

    slab_no = owner % dr.opaque(mi.UInt32, n_slabs)
    keep = covers(owner, True) & ~covers(owner - 1, slab_no > 0)
    idx = dr.compress(keep)
    ijk = dr.gather(mi.Vector3i, ijk, idx)
    face = dr.gather(mi.UInt32, slabs["face"], dr.gather(mi.UInt32, owner, idx))
    centre = mi.Point3f(*(dr.gather(mi.Float, c, idx) for c in centre))
    dr.eval(ijk, face, centre)
    return ijk, face, centre


def _block_index(bx, by, bz, dims):
    """Index into the dense block table of blocks (bx, by, bz) (numpy or Dr.Jit
    integers; ``dims`` the blocks per axis): the build and the queries share it."""
    return bx + dims[0] * (by + dims[1] * bz)


def _in_block(x, y, z, zorder=None):
    """A cell's place among its block's 2^(3·BLOCK_BITS) slots, from its integer
    coordinates (numpy or Dr.Jit integers): along a Z-order curve (bit b of x, y, z
    at 3b, 3b + 1, 3b + 2) where ``zorder`` (default :data:`ZORDER_SLOTS`), else x
    fastest."""
    side = (1 << BLOCK_BITS) - 1
    if not (ZORDER_SLOTS if zorder is None else zorder):
        return (x & side) | ((y & side) << BLOCK_BITS) | ((z & side) << (2 * BLOCK_BITS))
    out = 0
    for b in range(BLOCK_BITS):
        for k, c in enumerate((x, y, z)):
            out = out | (((c >> b) & 1) << (3 * b + k))
    return out


def morton_codes(ijk, bits: int = 21):
    """Z-order codes of non-negative integer coordinates (N, 3) below 2^bits (bits ≤ 21:
    the code's 3·bits fit 64)."""
    code = np.zeros(len(ijk), dtype=np.uint64)
    q = ijk.astype(np.uint64)
    for bit in range(bits):
        for k in range(3):
            code |= ((q[:, k] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + k)
    return code
