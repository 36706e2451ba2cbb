"""The skeleton S (paper §2.1): points, segments and triangles, parsed from OBJ or inline text.

Two spellings are accepted by the ``skeleton`` parameter:

* a path to an OBJ file: ``v x y z`` vertices with ``p`` (points), ``l`` (polylines, each
  consecutive pair a segment) and ``f`` (polygons, fan-triangulated) elements; negative
  (relative) indices and ``v/vt/vn`` index triplets are understood;
* inline text, primitives separated by ``;`` or new lines:
  ``point x y z; segment x0 y0 z0 x1 y1 z1; triangle x0 y0 z0 x1 y1 z1 x2 y2 z2``.

Coordinates are in world space, the space of the transformed boundary.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np


class SkeletonError(ValueError):
    """A skeleton that cannot be parsed or is degenerate."""


@dataclass
class Skeleton:
    """Projection primitives of the paper's §2.1, as numpy arrays (world space)."""

    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))     # (Np, 3)
    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))  # (Ns, 2, 3)
    triangles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))  # (Nt, 3, 3)
    source: str = "<inline>"  # file name or "<inline>", for error messages

    @property
    def count(self) -> int:
        """Number of primitives of all kinds."""
        return len(self.points) + len(self.segments) + len(self.triangles)

    def vertices(self) -> np.ndarray:
        """Every vertex of every primitive, (N, 3)."""
        return np.concatenate([self.points.reshape(-1, 3), self.segments.reshape(-1, 3),
                               self.triangles.reshape(-1, 3)])

    def bbox(self) -> tuple[np.ndarray, np.ndarray]:
        v = self.vertices()
        return v.min(axis=0), v.max(axis=0)

    def sample(self, per_primitive: int = 33) -> tuple[np.ndarray, list[str]]:
        """Points on every primitive (vertices, along edges, over faces) with a label
        naming the primitive each comes from; used by the inside check."""
        pts, labels = [], []
        for i, p in enumerate(self.points):
            pts.append(p[None]); labels += [f"point {i} {fmt(p)}"]
        t = np.linspace(0.0, 1.0, per_primitive)[:, None]
        for i, (a, b) in enumerate(self.segments):
            pts.append(a + t * (b - a)); labels += [f"segment {i} {fmt(a)} -> {fmt(b)}"] * len(t)
        n = max(2, int(np.sqrt(2 * per_primitive)))
        u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
        keep = (u + v) <= 1.0
        u, v = u[keep][:, None], v[keep][:, None]
        for i, (a, b, c) in enumerate(self.triangles):
            pts.append(a + u * (b - a) + v * (c - a))
            labels += [f"triangle {i} {fmt(a)}, {fmt(b)}, {fmt(c)}"] * len(u)
        return np.concatenate(pts), labels

    def __repr__(self) -> str:
        return (f"Skeleton[source={self.source!r}, points={len(self.points)}, "
                f"segments={len(self.segments)}, triangles={len(self.triangles)}]")


def fmt(p) -> str:
    return "(" + ", ".join(f"{x:.4g}" for x in p) + ")"


def parse_skeleton(spec: str, base_dir: str | None = None) -> Skeleton:
    """Parse the ``skeleton`` parameter: an OBJ path or inline primitives."""
    if not isinstance(spec, str) or not spec.strip():
        raise SkeletonError("'skeleton' must be an OBJ path or inline primitives such as "
                            "'point 0 0 0; segment 0 0 0 0 1 0', got an empty value")
    text = spec.strip()
    path = text if base_dir is None or os.path.isabs(text) else os.path.join(base_dir, text)
    if os.path.isfile(path):
        with open(path, encoding="utf-8", errors="replace") as f:
            skel = _parse_obj(f.read(), path)
    elif text.lower().endswith(".obj"):
        raise SkeletonError(f"'skeleton': no such OBJ file '{path}'")
    else:
        skel = _parse_inline(text)
    _check_degenerate(skel)
    return skel


_ARITY = {"point": 3, "segment": 6, "triangle": 9}


def _parse_inline(text: str) -> Skeleton:
    pts, segs, tris = [], [], []
    for raw in text.replace("\n", ";").split(";"):
        words = raw.split()
        if not words:
            continue
        kind = words[0].lower()
        if kind not in _ARITY:
            raise SkeletonError(f"'skeleton': unknown primitive '{words[0]}' in '{raw.strip()}'"
                                "; allowed: point, segment, triangle")
        try:
            vals = [float(w) for w in words[1:]]
        except ValueError:
            raise SkeletonError(f"'skeleton': non-numeric coordinate in '{raw.strip()}'") from None
        if len(vals) != _ARITY[kind]:
            raise SkeletonError(f"'skeleton': '{kind}' needs {_ARITY[kind]} numbers, got "
                                f"{len(vals)} in '{raw.strip()}'")
        {"point": pts, "segment": segs, "triangle": tris}[kind].append(vals)
    return _make(pts, segs, tris, "<inline>")


def _parse_obj(text: str, source: str) -> Skeleton:
    verts, pts, segs, tris = [], [], [], []

    def index(tok: str, lineno: int) -> int:
        try:
            i = int(tok.split("/")[0])
        except ValueError:
            raise SkeletonError(f"'skeleton' {source}:{lineno}: bad index '{tok}'") from None
        j = i - 1 if i > 0 else len(verts) + i
        if not 0 <= j < len(verts):
            raise SkeletonError(f"'skeleton' {source}:{lineno}: vertex index {i} out of range "
                                f"(only {len(verts)} vertices defined so far)")
        return j

    for lineno, line in enumerate(text.splitlines(), 1):
        words = line.split("#", 1)[0].split()
        if not words:
            continue
        tag, args = words[0], words[1:]
        if tag == "v":
            if len(args) < 3:
                raise SkeletonError(f"'skeleton' {source}:{lineno}: 'v' needs 3 coordinates")
            verts.append([float(a) for a in args[:3]])
        elif tag == "p":
            pts += [verts[index(a, lineno)] for a in args]
        elif tag == "l":
            ids = [index(a, lineno) for a in args]
            segs += [[*verts[a], *verts[b]] for a, b in zip(ids, ids[1:])]
        elif tag == "f":
            ids = [index(a, lineno) for a in args]
            tris += [[*verts[ids[0]], *verts[b], *verts[c]] for b, c in zip(ids[1:], ids[2:])]
    skel = _make(pts, segs, tris, source)
    if skel.count == 0:
        raise SkeletonError(f"'skeleton' {source}: no p, l or f element, so no primitive "
                            f"(found {len(verts)} vertices)")
    return skel


def _make(pts, segs, tris, source) -> Skeleton:
    return Skeleton(np.asarray(pts, dtype=np.float64).reshape(-1, 3),
                    np.asarray(segs, dtype=np.float64).reshape(-1, 2, 3),
                    np.asarray(tris, dtype=np.float64).reshape(-1, 3, 3), source)


def _check_degenerate(skel: Skeleton) -> None:
    if skel.count == 0:
        raise SkeletonError("'skeleton' holds no primitive")
    if not np.all(np.isfinite(skel.vertices())):
        raise SkeletonError(f"'skeleton' {skel.source}: coordinates must be finite")
    # Zero-length segments and zero-area triangles are demoted to points / segments,
    # so the projections never divide by a vanishing length.
    seg_len = np.linalg.norm(skel.segments[:, 1] - skel.segments[:, 0], axis=-1)
    short = seg_len < 1e-9
    e1 = skel.triangles[:, 1] - skel.triangles[:, 0]
    e2 = skel.triangles[:, 2] - skel.triangles[:, 0]
    area = np.linalg.norm(np.cross(e1, e2), axis=-1)
    flat = area < 1e-12
    if short.any() or flat.any():
        pts = [skel.points, skel.segments[short, 0]]
        segs = [skel.segments[~short]]
        for t in skel.triangles[flat]:
            d = [np.linalg.norm(t[i] - t[j]) for i, j in ((0, 1), (1, 2), (0, 2))]
            i, j = ((0, 1), (1, 2), (0, 2))[int(np.argmax(d))]
            if max(d) < 1e-9:
                pts.append(t[None, 0])
            else:
                segs.append(np.stack([t[i], t[j]])[None])
        skel.points = np.concatenate(pts).reshape(-1, 3)
        skel.segments = np.concatenate(segs).reshape(-1, 2, 3)
        skel.triangles = skel.triangles[~flat]
