"""Parametric rigid objects for the push world: polyflaps, boxes, prisms, convex meshes, primitives.

A `Shape` is a union of convex pieces (boxes, convex polyhedra, cylinders, spheres) given in the
object frame; a prism of a non-convex outline is the union of its outline's convex parts
(`convex_parts`), so it keeps its concavities. It knows its MJCF (`mjcf_assets`, `mjcf_geoms`), samples points uniformly in its
volume, reports its axis-aligned extent and round-trips through a JSON-able dict.

Lengths are in metres, angles in degrees. Presets (`PRESET_NAMES`, `preset(name)`) are the paper's
objects (Kopicki et al., Tables I and II); docs/world.md lists exactly what each one changes.
"""

from __future__ import annotations

import math
import os
import struct
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull

from pushrs.rotations import mat_to_quat

__all__ = [
    "PRESET_NAMES",
    "Shape",
    "box",
    "convex_parts",
    "cylinder",
    "from_dict",
    "mesh",
    "polyflap",
    "preset",
    "prism",
    "sphere",
]

#: Paper's polyflap: two square 14 x 14 cm flaps (Kopicki et al., Section V).
POLYFLAP_SIZE = 0.14
#: Bend (angle between the two flaps) of the default polyflap: an L / inverted-V profile.
POLYFLAP_BEND_DEG = 90.0
#: Sheet thickness: thin like card, thick enough for stable MuJoCo contacts at a 2 ms timestep.
POLYFLAP_THICKNESS = 0.005
#: Paper's box: a 16 x 5 x 12 cm parallelepiped (width x depth x height).
BOX_SIZE = (0.16, 0.05, 0.12)
#: Points on a sphere's/cylinder's surface used as its hull for drop heights and extents.
_ROUND_POINTS = 96


#: Every object is between these sizes (m) along each axis of its frame, and a mesh or a
#: polyflap's sheet at least `MIN_THICKNESS` thick: outside them the push world's contacts and
#: the error measure are meaningless (a 1e-9 m sheet never moves, a 1e300 m box gives E = inf).
MIN_SIZE = 1e-3
MAX_SIZE = 10.0
MIN_THICKNESS = 1e-3
#: Most vertices of a non-convex outline cut into convex parts (after its straight runs are
#: merged): the cut grows as their square, about 2 s at this many; the MIT butterfly has 114.
MAX_OUTLINE_VERTICES = 2_000
#: Largest mesh read: faces (binary or ASCII STL triangles, OBJ `f` lines) and vertices.
MAX_MESH_FACES = 1_000_000
MAX_MESH_VERTICES = 3_000_000


def _check_extent(kind: str, extent: np.ndarray) -> None:
    ext = np.asarray(extent, dtype=np.float64)
    if not (np.all(np.isfinite(ext)) and np.all(ext >= MIN_SIZE) and np.all(ext <= MAX_SIZE)):
        raise ValueError(f"shape: a {kind} of extent {np.array2string(ext, precision=4)} m; "
                         f"objects must be {MIN_SIZE * 1000:g} mm to {MAX_SIZE:g} m along every "
                         "axis")


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name}: must be a positive finite number, got {value}")
    return value


# ---------------------------------------------------------------------------- convex pieces


class _Piece:
    """One convex part of a shape, in the object frame."""

    kind: str

    def volume(self) -> float:
        raise NotImplementedError

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError

    def contains(self, p: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def hull_points(self) -> np.ndarray:
        raise NotImplementedError

    def mjcf_asset(self, name: str) -> str:
        return ""

    def mjcf_geom(self, name: str, attrs: str) -> str:
        raise NotImplementedError


def _fmt(v: Sequence[float]) -> str:
    return " ".join(repr(float(x)) for x in v)


class _BoxPiece(_Piece):
    kind = "box"

    def __init__(self, half: Sequence[float], pos: Sequence[float], rot: np.ndarray) -> None:
        self.half = np.asarray(half, dtype=np.float64)
        self.pos = np.asarray(pos, dtype=np.float64)
        self.rot = np.asarray(rot, dtype=np.float64)

    def volume(self) -> float:
        return float(8 * np.prod(self.half))

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        local = rng.uniform(-1.0, 1.0, size=(n, 3)) * self.half
        return local @ self.rot.T + self.pos

    def contains(self, p: np.ndarray) -> np.ndarray:
        local = (p - self.pos) @ self.rot
        return np.all(np.abs(local) <= self.half * (1 + 1e-9), axis=1)

    def hull_points(self) -> np.ndarray:
        signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        return (signs * self.half) @ self.rot.T + self.pos

    def mjcf_geom(self, name: str, attrs: str) -> str:
        q = mat_to_quat(self.rot)
        return (
            f'<geom name="{name}" type="box" size="{_fmt(self.half)}" pos="{_fmt(self.pos)}" '
            f'quat="{_fmt(q)}" {attrs}/>'
        )


class _ConvexPiece(_Piece):
    kind = "convex"

    def __init__(self, vertices: np.ndarray) -> None:
        v = np.asarray(vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 4:
            raise ValueError(f"vertices: expected (M >= 4, 3), got {v.shape}")
        try:
            hull = ConvexHull(v)
        except Exception as exc:  # qhull: flat or degenerate point sets
            raise ValueError(f"vertices: do not span a volume ({exc.__class__.__name__})") from exc
        self.vertices = v[hull.vertices]
        self._eq = hull.equations  # (F, 4): n . x + c <= 0 inside
        centre = self.vertices.mean(axis=0)
        tets = np.stack(
            [np.broadcast_to(centre, (len(hull.simplices), 3))]
            + [v[hull.simplices[:, i]] for i in range(3)],
            axis=1,
        )  # (F, 4, 3)
        e = tets[:, 1:] - tets[:, :1]
        vols = np.abs(np.linalg.det(e)) / 6.0
        self._tets = tets
        self._vol = float(vols.sum())
        if self._vol <= 0:
            raise ValueError("vertices: do not span a volume")
        self._p = vols / self._vol

    def volume(self) -> float:
        return self._vol

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        idx = rng.choice(len(self._tets), size=n, p=self._p)
        w = rng.dirichlet(np.ones(4), size=n)  # uniform in a simplex
        return np.einsum("nk,nkd->nd", w, self._tets[idx])

    def contains(self, p: np.ndarray) -> np.ndarray:
        return np.all(p @ self._eq[:, :3].T + self._eq[:, 3] <= 1e-9, axis=1)

    def hull_points(self) -> np.ndarray:
        return self.vertices

    def mjcf_asset(self, name: str) -> str:
        return f'<mesh name="{name}" vertex="{_fmt(self.vertices.ravel())}"/>'

    def mjcf_geom(self, name: str, attrs: str) -> str:
        return f'<geom name="{name}" type="mesh" mesh="{name}" {attrs}/>'


class _CylinderPiece(_Piece):
    kind = "cylinder"

    def __init__(self, radius: float, half_height: float) -> None:
        self.radius = radius
        self.half_height = half_height

    def volume(self) -> float:
        return math.pi * self.radius**2 * 2 * self.half_height

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        r = self.radius * np.sqrt(rng.uniform(size=n))
        a = rng.uniform(0, 2 * math.pi, size=n)
        z = rng.uniform(-self.half_height, self.half_height, size=n)
        return np.stack([r * np.cos(a), r * np.sin(a), z], axis=1)

    def contains(self, p: np.ndarray) -> np.ndarray:
        return (np.hypot(p[:, 0], p[:, 1]) <= self.radius) & (np.abs(p[:, 2]) <= self.half_height)

    def hull_points(self) -> np.ndarray:
        a = np.linspace(0, 2 * math.pi, _ROUND_POINTS, endpoint=False)
        ring = np.stack([self.radius * np.cos(a), self.radius * np.sin(a)], axis=1)
        return np.concatenate(
            [np.c_[ring, np.full(len(a), -self.half_height)],
             np.c_[ring, np.full(len(a), self.half_height)]]
        )

    def mjcf_geom(self, name: str, attrs: str) -> str:
        return (
            f'<geom name="{name}" type="cylinder" size="{self.radius!r} {self.half_height!r}" '
            f"{attrs}/>"
        )


class _SpherePiece(_Piece):
    kind = "sphere"

    def __init__(self, radius: float) -> None:
        self.radius = radius

    def volume(self) -> float:
        return 4.0 / 3.0 * math.pi * self.radius**3

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return d * (self.radius * np.cbrt(rng.uniform(size=n)))[:, None]

    def contains(self, p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(p, axis=1) <= self.radius

    def hull_points(self) -> np.ndarray:
        k = np.arange(_ROUND_POINTS) + 0.5  # Fibonacci sphere
        z = 1 - 2 * k / _ROUND_POINTS
        a = math.pi * (1 + 5**0.5) * k
        r = np.sqrt(1 - z * z)
        return self.radius * np.stack([r * np.cos(a), r * np.sin(a), z], axis=1)

    def mjcf_geom(self, name: str, attrs: str) -> str:
        return f'<geom name="{name}" type="sphere" size="{self.radius!r}" {attrs}/>'


# ---------------------------------------------------------------------------- Shape


def _axis_rotations() -> np.ndarray:
    """(24, 3, 3) the rotations that permute the axes with signs, the identity first."""
    import itertools

    out = []
    for perm in itertools.permutations(range(3)):
        # The permutation's parity times the signs' product is the determinant (no LAPACK).
        parity = (-1) ** sum(perm[i] > perm[j] for i in range(3) for j in range(i + 1, 3))
        for signs in itertools.product((1.0, -1.0), repeat=3):
            if parity * signs[0] * signs[1] * signs[2] > 0:
                m = np.zeros((3, 3))
                m[range(3), perm] = signs
                out.append(m)
    return np.array(out)


class Shape:
    """A rigid object: a union of convex pieces in the object frame.

    Build shapes with `polyflap`, `box`, `prism`, `mesh`, `cylinder`, `sphere` or `preset`; do not
    call the constructor directly.

    Attributes:
        name: the preset name, or a descriptive name.
        kind: "polyflap", "box", "prism", "mesh", "cylinder" or "sphere".
        params: the construction parameters (JSON-able), as `to_dict()["params"]`.
    """

    def __init__(self, kind: str, name: str, params: dict[str, Any], pieces: list[_Piece]):
        self.kind = kind
        self.name = name
        self.params = params
        self._pieces = pieces
        _check_extent(kind, self.extent)
        vols = np.array([p.volume() for p in pieces])
        self._piece_p = vols / vols.sum()
        self._symmetries: np.ndarray | None = None  # symmetries(), once asked

    def __repr__(self) -> str:
        return f"Shape({self.name!r}, kind={self.kind!r})"

    def __eq__(self, other: object) -> bool:
        return self is other or (isinstance(other, Shape) and self.to_dict() == other.to_dict())

    def __hash__(self) -> int:
        return hash((self.kind, self.name))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description {"kind", "name", "params"}; `from_dict` rebuilds the shape."""
        return {"kind": self.kind, "name": self.name, "params": _jsonable(self.params)}

    @property
    def hull_points(self) -> np.ndarray:
        """(M, 3) points whose convex hull contains the shape (vertices; round parts sampled)."""
        return np.concatenate([p.hull_points() for p in self._pieces])

    @property
    def extent(self) -> np.ndarray:
        """(3,) axis-aligned size of the shape in the object frame, in metres."""
        h = self.hull_points
        return h.max(axis=0) - h.min(axis=0)

    @property
    def volume(self) -> float:
        """Sum of the pieces' volumes in m^3 (overlaps at polyflap hinges counted twice)."""
        return float(sum(p.volume() for p in self._pieces))

    @property
    def n_geoms(self) -> int:
        """Number of MuJoCo geoms the shape becomes."""
        return len(self._pieces)

    def symmetries(self) -> np.ndarray:
        """(G, 3, 3) the rotations of the object frame about its origin, among the 24 that
        permute its axes (with signs, determinant +1), that map the shape onto itself: every
        piece's hull points onto those of a piece of the same kind and size, to 1e-6 of the
        shape's size. The identity comes first. A box with three different sides has 4 (the
        half turns about its axes), a cube 24, the paper's polyflap 2 (the half turn about the
        vertical that swaps its flaps). The ``"heading"`` representation
        (:func:`pushrs.features.canonical_symmetry`) describes states that differ by one of
        them alike, so that their learning samples pool."""
        if self._symmetries is None:
            from scipy.spatial import cKDTree

            pts = [np.asarray(p.hull_points(), dtype=np.float64) for p in self._pieces]
            trees = [cKDTree(p) for p in pts]
            kinds = [type(p).__name__ for p in self._pieces]
            scale = max(float(np.abs(np.concatenate(pts)).max()), 1e-12)
            tol = 1e-6 * scale

            def lands_on(q, i, j):  # piece i's points q, turned, on piece j's
                return kinds[j] == kinds[i] and len(pts[j]) == len(q) and \
                    float(trees[j].query(q)[0].max()) <= tol

            found = []
            for r in _axis_rotations():
                free = list(range(len(pts)))
                for i, p in enumerate(pts):
                    q = p @ r.T
                    match = next((j for j in free if lands_on(q, i, j)), None)
                    if match is None:
                        break
                    free.remove(match)
                else:
                    found.append(r)
            self._symmetries = np.array(found)
        return self._symmetries.copy()

    def box_pieces(self) -> np.ndarray | None:
        """The shape's boxes as (P, 15) rows (half sizes, centre, row-major rotation, in the
        object frame) when every piece is a box, else None: what the core's closed-form
        proximity takes (``_core.rollouts``)."""
        if not all(isinstance(p, _BoxPiece) for p in self._pieces):
            return None
        return np.array([np.concatenate([p.half, p.pos, p.rot.ravel()]) for p in self._pieces])

    def sample_points(self, n: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """Points uniformly distributed in the shape's volume, in the object frame.

        Overlapping pieces are handled by rejection: a point drawn from one piece is kept with
        probability 1 / (number of pieces containing it), which makes the union uniform.

        Args:
            n: number of points (>= 0).
            rng: a `numpy.random.Generator` or a seed.

        Returns:
            (n, 3) float64 points.

        Raises:
            ValueError: if `n` is negative.
        """
        if n < 0:
            raise ValueError(f"n: must be >= 0, got {n}")
        rng = np.random.default_rng(rng)
        if len(self._pieces) == 1:
            return self._pieces[0].sample(n, rng)
        out: list[np.ndarray] = []
        have = 0
        while have < n:
            m = max(2 * (n - have), 16)
            idx = rng.choice(len(self._pieces), size=m, p=self._piece_p)
            for k, piece in enumerate(self._pieces):
                sel = idx == k
                if not sel.any():
                    continue
                pts = piece.sample(int(sel.sum()), rng)
                count = sum(q.contains(pts).astype(int) for q in self._pieces)
                keep = rng.uniform(size=len(pts)) * np.maximum(count, 1) < 1.0
                out.append(pts[keep])
                have += int(keep.sum())
        pts = np.concatenate(out)
        return pts[rng.permutation(len(pts))[:n]]

    def mjcf_assets(self, prefix: str) -> str:
        """MJCF `<asset>` children (meshes) for this shape; geoms name them `{prefix}_{i}`."""
        return "".join(p.mjcf_asset(f"{prefix}_{i}") for i, p in enumerate(self._pieces))

    def mjcf_geoms(self, prefix: str, **attrs: Any) -> str:
        """MJCF `<geom>` elements (object frame) for the body that carries this shape.

        Args:
            prefix: geom (and mesh) names are `{prefix}_{i}`.
            **attrs: extra geom attributes, e.g. contype=1, rgba="1 0 0 1"; a value that is a list
                gives one value per geom (used for per-geom masses).
        """
        out = []
        for i, p in enumerate(self._pieces):
            parts = []
            for k, v in attrs.items():
                if isinstance(v, (list, tuple)):
                    v = v[i]
                parts.append(f'{k}="{v}"')
            out.append(p.mjcf_geom(f"{prefix}_{i}", " ".join(parts)))
        return "\n".join(out)

    def piece_volumes(self) -> list[float]:
        """Volume of each geom in m^3, in geom order."""
        return [p.volume() for p in self._pieces]


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer, int)) and not isinstance(v, bool):
        return int(v)
    return v


# ---------------------------------------------------------------------------- families


def _rot_columns(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=1)


def polyflap(
    width: float = POLYFLAP_SIZE,
    length: float = POLYFLAP_SIZE,
    bend_angle: float = POLYFLAP_BEND_DEG,
    skew_angle: float = 0.0,
    thickness: float = POLYFLAP_THICKNESS,
    *,
    name: str | None = None,
) -> Shape:
    """A polyflap: two flat flaps of one sheet joined along an edge (the hinge) at a bend angle.

    Think of a `width` x `2 length` sheet of card folded across its middle. Each flap is `width`
    along the hinge (object y axis) and `length` from the hinge to its far edge; the flaps are
    symmetric about the object's x = 0 plane, forming an inverted V (hinge on top) in the object
    frame, whose origin is the centre of the axis-aligned bounding box. With `skew_angle` != 0 the
    sheet is sheared before folding: the edges across the hinge lean by `skew_angle`, so each flap
    is a parallelogram with the same width, the same perpendicular length and the same area, whose
    far edge is offset by `length * tan(skew)` along the hinge (+y for one flap, -y for the other).

    Unskewed flaps are MuJoCo boxes; skewed ones are convex meshes (parallelepipeds), both of
    `thickness` centred on the flap's mid-surface.

    Args:
        width: flap size along the hinge in metres (> 0).
        length: flap size from hinge to far edge in metres (> 0).
        bend_angle: angle between the flaps in degrees, in (0, 180]; 180 is a flat sheet.
        skew_angle: shear of the flaps in degrees, in (-90, 90).
        thickness: sheet thickness in metres (> 0).
        name: shape name (default "polyflap").

    Raises:
        ValueError: naming the parameter, for non-positive sizes, a bend outside (0, 180] or a
            skew with |skew| >= 90.
    """
    width = _positive("width", width)
    length = _positive("length", length)
    thickness = _positive("thickness", thickness)
    if thickness < MIN_THICKNESS:
        raise ValueError(f"thickness: must be at least {MIN_THICKNESS} m, got {thickness}")
    bend_angle = float(bend_angle)
    skew_angle = float(skew_angle)
    if not (math.isfinite(bend_angle) and 0.0 < bend_angle <= 180.0):
        raise ValueError(f"bend_angle: must be in (0, 180] degrees, got {bend_angle}")
    if not (math.isfinite(skew_angle) and abs(skew_angle) < 90.0):
        raise ValueError(f"skew_angle: must be in (-90, 90) degrees, got {skew_angle}")
    half = math.radians(bend_angle) / 2
    y = np.array([0.0, 1.0, 0.0])
    shear = length * math.tan(math.radians(skew_angle))
    flaps = []
    for sign in (1.0, -1.0):
        u = np.array([sign * math.sin(half), 0.0, -math.cos(half)])  # from hinge to far edge
        nrm = np.cross(u, y)
        flaps.append((u, nrm, sign * shear))
    # Bounding-box centre from the flaps' corners, so the object frame is centred.
    corners = []
    for u, nrm, off in flaps:
        for a in (-0.5, 0.5):
            for b in (0.0, 1.0):
                for c in (-0.5, 0.5):
                    corners.append(a * width * y + b * (length * u + off * y) + c * thickness * nrm)
    corners = np.array(corners)
    centre = 0.5 * (corners.max(axis=0) + corners.min(axis=0))
    pieces: list[_Piece] = []
    for u, nrm, off in flaps:
        if skew_angle == 0.0:
            pos = 0.5 * length * u - centre
            pieces.append(_BoxPiece((length / 2, width / 2, thickness / 2), pos, _rot_columns(u, y)))
        else:
            v = []
            for a in (-0.5, 0.5):
                for b in (0.0, 1.0):
                    for c in (-0.5, 0.5):
                        v.append(a * width * y + b * (length * u + off * y) + c * thickness * nrm)
            pieces.append(_ConvexPiece(np.array(v) - centre))
    params = {"width": width, "length": length, "bend_angle": bend_angle, "skew_angle": skew_angle,
                  "thickness": thickness}
    return Shape("polyflap", name or "polyflap", params, pieces)


def box(
    width: float = BOX_SIZE[0],
    depth: float = BOX_SIZE[1],
    height: float = BOX_SIZE[2],
    *,
    name: str | None = None,
) -> Shape:
    """A box (parallelepiped) `width` x `depth` x `height` along the object's x, y, z, centred.

    Args:
        width, depth, height: full sizes in metres (> 0); the paper's box is 0.16 x 0.05 x 0.12.
        name: shape name (default "box").

    Raises:
        ValueError: naming the parameter, for non-positive sizes.
    """
    size = (_positive("width", width), _positive("depth", depth), _positive("height", height))
    piece = _BoxPiece(np.array(size) / 2, (0.0, 0.0, 0.0), np.eye(3))
    return Shape("box", name or "box", {"width": size[0], "depth": size[1], "height": size[2]}, [piece])


def cylinder(radius: float, height: float, *, name: str | None = None) -> Shape:
    """A solid cylinder with its axis along the object's z, centred at the origin.

    Raises:
        ValueError: naming the parameter, for non-positive sizes.
    """
    radius = _positive("radius", radius)
    height = _positive("height", height)
    return Shape("cylinder", name or "cylinder", {"radius": radius, "height": height},
                 [_CylinderPiece(radius, height / 2)])


def sphere(radius: float, *, name: str | None = None) -> Shape:
    """A solid sphere centred at the origin.

    Raises:
        ValueError: naming the parameter, for a non-positive radius.
    """
    radius = _positive("radius", radius)
    return Shape("sphere", name or "sphere", {"radius": radius}, [_SpherePiece(radius)])


def _read_mesh_vertices(path: str) -> np.ndarray:
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".obj", ".stl"):
        raise ValueError(f"path: expected an .obj or .stl file, got {path!r}")
    from pushrs import _files

    raw = _files.read_regular(path, "mesh", _files.MAX_MESH_BYTES)
    if ext == ".obj" or (raw[:5].lower() == b"solid" and b"facet" in raw[:1000]):
        key, n_fields = (b"v", 4) if ext == ".obj" else (b"vertex", 4)
        face = b"f" if ext == ".obj" else b"facet"
        verts, faces = [], 0
        for n, line in enumerate(raw.splitlines(), start=1):
            parts = line.split()
            if not parts:
                continue
            if parts[0] == face:
                faces += 1
                if faces > MAX_MESH_FACES:
                    raise ValueError(f"path: {path!r} has more than {MAX_MESH_FACES} faces")
            elif parts[0] == key and len(parts) >= n_fields:
                if ext == ".stl" and len(parts) != n_fields:
                    continue
                if len(verts) >= MAX_MESH_VERTICES:
                    raise ValueError(f"path: {path!r} has more than {MAX_MESH_VERTICES} "
                                     "vertices")
                try:
                    verts.append([float(p) for p in parts[1:4]])
                except ValueError:
                    raise ValueError(f"path: {path!r} line {n}: not a vertex "
                                     f"({line[:60].decode('utf-8', 'replace')!r})") from None
        out = np.array(verts, dtype=np.float64).reshape(-1, 3)
    else:  # binary STL: an 80-byte header, a triangle count, 50 bytes per triangle
        if len(raw) < 84:
            raise ValueError(f"path: {path!r} is too short to be a binary STL")
        (count,) = struct.unpack("<I", raw[80:84])
        if len(raw) != 84 + 50 * count:
            raise ValueError(f"path: {path!r} is a damaged binary STL: its count field says "
                             f"{count} triangles, its size {len(raw)} bytes holds "
                             f"{(len(raw) - 84) / 50:g}")
        if count > MAX_MESH_FACES:
            raise ValueError(f"path: {path!r} has {count} faces, more than {MAX_MESH_FACES}")
        rec = np.frombuffer(raw, dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)),
                                                  ("a", "<u2")]), count=count, offset=84)
        out = rec["v"].reshape(-1, 3).astype(np.float64)
    if not np.all(np.isfinite(out)):
        raise ValueError(f"path: {path!r} has non-finite vertex coordinates")
    return out


def mesh(path: str | os.PathLike[str], *, scale: float = 1.0, name: str | None = None) -> Shape:
    """A convex object from an OBJ or STL file: the convex hull of the file's vertices.

    The object frame is the file's frame (vertices times `scale`, in metres). The hull's vertices
    are kept in `to_dict()`, so a saved dataset does not need the file.

    Args:
        path: an .obj or .stl (binary or ASCII) file.
        scale: factor applied to the file's coordinates (> 0), e.g. 0.001 for millimetres.
        name: shape name (default: the file's stem).

    Raises:
        ValueError: for an unknown extension, an unreadable or flat mesh, a non-positive scale.
        FileNotFoundError: if the file does not exist.
    """
    scale = _positive("scale", scale)
    path = os.fspath(path)
    verts = _read_mesh_vertices(path) * scale
    if len(verts) < 4:
        raise ValueError(f"path: {path!r} has fewer than 4 vertices")
    stem = os.path.splitext(os.path.basename(path))[0]
    return _mesh_from_vertices(verts, name or stem, source=path)


def _mesh_from_vertices(verts: np.ndarray, name: str, source: str | None = None) -> Shape:
    verts = np.asarray(verts, dtype=np.float64)
    if verts.ndim == 2 and len(verts) and not (np.all(np.isfinite(verts))
                                               and np.max(np.abs(verts)) <= MAX_SIZE):
        raise ValueError(f"vertices: coordinates must be finite and within {MAX_SIZE:g} m of the "
                         "origin (check the scale)")
    piece = _ConvexPiece(verts)
    # thinnest width over the hull's facet normals (the minimal width of a convex body is
    # attained at a facet normal or between two edges; the facets bound it from above)
    proj = piece.vertices @ piece._eq[:, :3].T
    thickness = float(np.min(proj.max(axis=0) - proj.min(axis=0)))
    if thickness < MIN_THICKNESS:
        raise ValueError(f"vertices: the mesh is {thickness:.3g} m thin, less than the "
                         f"{MIN_THICKNESS} m a pushed object must be")
    params = {"vertices": piece.vertices.tolist(), "source": source}
    return Shape("mesh", name, params, [piece])


# ---------------------------------------------------------------------------- polygons

#: Relative tolerance (of the outline's size, squared) of the decomposition's orientation tests.
_POLY_EPS = 1e-12
#: A vertex of a non-convex outline within this fraction of the outline's size of the line
#: through its neighbours is dropped before the decomposition: digitised outlines (the MIT
#: butterfly) wobble by far less than a micron between points on a straight or convex stretch,
#: and each wobble would otherwise cost a convex part.
_STRAIGHT = 1e-5


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - \
        (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])


def _pairs_from(n: int, start: int, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """The pairs (i, j), j >= i + 2, of the rows i in [start, start + rows) of n edges."""
    i = np.arange(start, min(start + rows, n))
    counts = np.maximum(n - i - 2, 0)
    ii = np.repeat(i, counts)
    offsets = np.arange(len(ii)) - np.repeat(np.cumsum(counts) - counts, counts)
    return ii, ii + 2 + offsets


def _simple_ccw(pts: np.ndarray) -> np.ndarray:
    """The outline counter-clockwise, its repeated and collinear vertices dropped.

    Raises:
        ValueError: naming the outline, if two of its edges cross or touch away from a shared
            vertex (a polygon that is not simple has no inside to extrude).
    """
    keep = np.r_[True, np.any(np.abs(np.diff(pts, axis=0)) > 0, axis=1)]
    pts = pts[keep]
    if len(pts) > 1 and np.array_equal(pts[0], pts[-1]):
        pts = pts[:-1]
    x, y = pts[:, 0], pts[:, 1]
    if float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) < 0:
        pts = pts[::-1].copy()
    # a vertex within `_STRAIGHT` of the line through its neighbours is dropped (never two
    # neighbours in one pass, so no vertex moves the outline by more than that)
    tol = _STRAIGHT * float(np.ptp(pts, axis=0).max())
    while len(pts) > 3:
        prev, nxt = np.roll(pts, 1, axis=0), np.roll(pts, -1, axis=0)
        chord = np.maximum(np.linalg.norm(nxt - prev, axis=1), 1e-300)
        straight = np.abs(_cross(prev, pts, nxt)) / chord <= tol
        if not straight.any():
            break
        drop = np.zeros(len(pts), dtype=bool)
        for k in np.flatnonzero(straight):
            if not drop[k - 1] and not (k == len(pts) - 1 and drop[0]):
                drop[k] = True
        if len(pts) - drop.sum() < 3:
            break
        pts = pts[~drop]
    n = len(pts)
    a, b = pts, np.roll(pts, -1, axis=0)

    def on(p, q, r, d):  # r on the segment p-q, given d = cross(p, q, r) == 0
        return (d == 0) & (np.minimum(p[:, 0], q[:, 0]) <= r[:, 0]) & \
            (r[:, 0] <= np.maximum(p[:, 0], q[:, 0])) & \
            (np.minimum(p[:, 1], q[:, 1]) <= r[:, 1]) & (r[:, 1] <= np.maximum(p[:, 1], q[:, 1]))

    # every pair of edges that are not neighbours must not meet; the pairs in blocks of about
    # a million, so that a finely digitised outline does not need gigabytes
    rows = max(1, 1_000_000 // max(n, 1))
    for start in range(0, n, rows):
        i, j = _pairs_from(n, start, rows)
        far = (j - i) % n != n - 1
        i, j = i[far], j[far]
        d1 = _cross(a[i], b[i], a[j])
        d2 = _cross(a[i], b[i], b[j])
        d3 = _cross(a[j], b[j], a[i])
        d4 = _cross(a[j], b[j], b[i])
        meet = ((d1 * d2 < 0) & (d3 * d4 < 0)) | on(a[i], b[i], a[j], d1) | \
            on(a[i], b[i], b[j], d2) | on(a[j], b[j], a[i], d3) | on(a[j], b[j], b[i], d4)
        if meet.any():
            k = int(np.argmax(meet))
            raise ValueError(f"outline: not a simple polygon (edges {i[k]} and {j[k]} meet); an "
                             "outline must not cross or touch itself")
    return pts


def _triangulate(pts: np.ndarray) -> list[list[int]]:
    """Ear clipping of a simple counter-clockwise polygon: triangles as vertex indices."""
    scale = float(np.ptp(pts, axis=0).max())
    tol = _POLY_EPS * scale * scale
    idx = list(range(len(pts)))
    tris: list[list[int]] = []
    while len(idx) > 3:
        m = len(idx)
        p = pts[idx]
        turn = _cross(np.roll(p, 1, axis=0), p, np.roll(p, -1, axis=0))
        reflex = np.flatnonzero(turn <= tol)
        for k in range(m):
            if turn[k] <= tol:
                continue
            u, v, w = (k - 1) % m, k, (k + 1) % m
            others = reflex[(reflex != u) & (reflex != w)]
            q = p[others]
            inside = (_cross(p[u], p[v], q) >= -tol) & (_cross(p[v], p[w], q) >= -tol) & \
                (_cross(p[w], p[u], q) >= -tol)
            if not inside.any():
                tris.append([idx[u], idx[v], idx[w]])
                del idx[v]
                break
        else:  # cannot happen for a simple polygon (two ears theorem); guard the loop
            raise ValueError("outline: could not be triangulated (is it simple?)")
    tris.append(idx)
    return tris


def _is_convex(pts: np.ndarray, poly: list[int], tol: float) -> bool:
    p = pts[poly]
    return bool(np.all(_cross(np.roll(p, 1, axis=0), p, np.roll(p, -1, axis=0)) >= -tol))


def convex_parts(outline: Any) -> list[np.ndarray]:
    """A simple polygon cut into convex polygons whose union it is exactly (no overlap): ear
    clipping, then every diagonal removed whose two sides merge into a convex polygon
    (Hertel & Mehlhorn), at most four times the fewest convex parts possible.

    Args:
        outline: (M, 2) vertices in order round the polygon, either way round.

    Returns:
        The parts, each (K >= 3, 2) counter-clockwise vertices of the outline.

    Raises:
        ValueError: naming the outline, if it is not (M >= 3, 2) finite numbers or not simple.
    """
    pts = np.asarray(outline, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3 or not np.all(np.isfinite(pts)):
        raise ValueError(f"outline: expected (M >= 3, 2) finite vertices, got shape {pts.shape}")
    if len(pts) > MAX_OUTLINE_VERTICES * 50:
        raise ValueError(f"outline: {len(pts):,} vertices; at most "
                         f"{MAX_OUTLINE_VERTICES * 50:,} are read")
    pts = _simple_ccw(pts)
    if len(pts) > MAX_OUTLINE_VERTICES:
        raise ValueError(f"outline: {len(pts):,} vertices once its straight runs are merged; a "
                         f"non-convex outline is cut with at most {MAX_OUTLINE_VERTICES:,} "
                         "(simplify it first)")
    scale = float(np.ptp(pts, axis=0).max())
    tol = _POLY_EPS * scale * scale
    polys: dict[int, list[int]] = dict(enumerate(_triangulate(pts)))
    n = len(pts)
    owner: dict[tuple[int, int], int] = {}  # directed edge -> the part it bounds
    for k, poly in polys.items():
        for a, b in zip(poly, poly[1:] + poly[:1]):
            owner[(a, b)] = k
    diagonals = [(a, b) for (a, b) in owner if (b - a) % n != 1 and a < b]
    # the longest diagonals first: the parts grow across the polygon's widest cuts
    diagonals.sort(key=lambda e: -float(np.sum((pts[e[0]] - pts[e[1]]) ** 2)))
    for a, b in diagonals:
        kp, kq = owner.get((a, b)), owner.get((b, a))
        if kp is None or kq is None or kp == kq:
            continue
        p, q = polys[kp], polys[kq]
        i, j = p.index(b), q.index(a)
        merged = p[i:] + p[:i]          # b ... a round p
        rest = q[j:] + q[:j]            # a ... b round q
        merged = merged + rest[1:-1]
        if not _is_convex(pts, merged, tol):
            continue
        del polys[kq]
        del owner[(a, b)], owner[(b, a)]
        polys[kp] = merged
        for e in zip(merged, merged[1:] + merged[:1]):
            owner[e] = kp
    return [pts[poly] for poly in polys.values()]


def prism(outline: Any, height: float, *, name: str | None = None) -> Shape:
    """A flat object: a 2-D outline in the object's x-y plane extruded `height` along z.

    The object frame is the outline's own frame (its origin need not be the centroid), with z up
    and the prism centred on z = 0, as every shape's frame is centred on its height.

    A convex outline (its area within 1e-6 of its convex hull's; collinear and repeated points
    allowed) is one convex piece, the hull of its vertices. Any other simple outline keeps its
    concavities: it is cut into convex parts whose union it is (`convex_parts`), each extruded
    into one piece, so the proximity queries, the features, `follow` and the MuJoCo replay all
    see the notches (a convex hull would put a probe that sits in one inside the object).

    Args:
        outline: (M, 2) vertices in metres, in order round the outline, either way round (a
            closing vertex equal to the first is dropped).
        height: the prism's height in metres (> 0).
        name: shape name (default "prism").

    Raises:
        ValueError: naming the argument, for an outline that is not (M >= 3, 2) finite numbers,
            has no area, or crosses or touches itself, or a non-positive height.
    """
    height = _positive("height", height)
    pts = np.asarray(outline, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3 or not np.all(np.isfinite(pts)):
        raise ValueError(f"outline: expected (M >= 3, 2) finite vertices, got shape {pts.shape}")
    if np.allclose(pts[0], pts[-1]):
        pts = pts[:-1]
    x, y = pts[:, 0], pts[:, 1]
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    try:
        hull_area = float(ConvexHull(pts).volume)
    except Exception as exc:  # qhull: collinear outlines
        raise ValueError(f"outline: has no area ({exc.__class__.__name__})") from exc
    convex = abs(hull_area - area) <= 1e-6 * hull_area
    parts = [pts] if convex else convex_parts(pts)  # refuses an outline that crosses itself
    pieces: list[_Piece] = [
        _ConvexPiece(np.concatenate([np.c_[p, np.full(len(p), -height / 2)],
                                     np.c_[p, np.full(len(p), height / 2)]])) for p in parts]
    params = {"outline": pts.tolist(), "height": height}
    return Shape("prism", name or "prism", params, pieces)


def from_dict(d: dict[str, Any]) -> Shape:
    """Rebuild a shape from `Shape.to_dict()`.

    Raises:
        ValueError: if `d` does not describe a known shape kind.
    """
    try:
        kind, name, params = d["kind"], d["name"], dict(d["params"])
    except (KeyError, TypeError) as exc:
        raise ValueError(f"d: not a shape dict ({exc})") from exc
    if kind == "polyflap":
        return polyflap(**params, name=name)
    if kind == "box":
        return box(**params, name=name)
    if kind == "cylinder":
        return cylinder(**params, name=name)
    if kind == "sphere":
        return sphere(**params, name=name)
    if kind == "prism":
        return prism(params["outline"], params["height"], name=name)
    if kind == "mesh":
        return _mesh_from_vertices(np.asarray(params["vertices"], float), name,
                                   params.get("source"))
    raise ValueError(f"d: unknown shape kind {kind!r}")


# ---------------------------------------------------------------------------- presets

#: Preset name -> (constructor, keyword arguments). See docs/world.md for what each one changes.
_PRESETS: dict[str, tuple[Any, dict[str, float]]] = {
    # The paper's polyflap: two 14 x 14 cm square flaps at 90 degrees.
    "polyflap": (polyflap, {}),
    # Flap width (along the hinge) x 0.5: 7 x 14 cm flaps.
    "polyflap-narrowed-50": (polyflap, {"width": POLYFLAP_SIZE * 0.5}),
    # Flap width (along the hinge) x 1.4: 19.6 x 14 cm flaps.
    "polyflap-widened-40": (polyflap, {"width": POLYFLAP_SIZE * 1.4}),
    # Sheet sheared by 15 / 30 / 40 degrees before folding (parallelogram flaps, same area).
    "polyflap-skewed-15": (polyflap, {"skew_angle": 15.0}),
    "polyflap-skewed-30": (polyflap, {"skew_angle": 30.0}),
    "polyflap-skewed-40": (polyflap, {"skew_angle": 40.0}),
    # The paper's box: 16 x 5 x 12 cm (width x depth x height).
    "box": (box, {}),
    # Width (the 16 cm side) x 0.6 -> 9.6 cm; depth and height unchanged.
    "box-narrowed-40": (box, {"width": BOX_SIZE[0] * 0.6}),
    # Width (the 16 cm side) x 1.3 -> 20.8 cm; depth and height unchanged.
    "box-widened-30": (box, {"width": BOX_SIZE[0] * 1.3}),
    # All three sides x 1.3 -> 20.8 x 6.5 x 15.6 cm.
    "box-enlarged-30": (box, {"width": BOX_SIZE[0] * 1.3, "depth": BOX_SIZE[1] * 1.3,
                              "height": BOX_SIZE[2] * 1.3}),
}

#: Names accepted by `preset`, in the paper's order (Tables I and II).
PRESET_NAMES: tuple[str, ...] = tuple(_PRESETS)


def preset(name: str) -> Shape:
    """One of the paper's objects by name (see `PRESET_NAMES` and docs/world.md).

    Raises:
        ValueError: for an unknown name (the message lists the known ones).
    """
    try:
        ctor, kwargs = _PRESETS[name]
    except KeyError:
        raise ValueError(f"name: unknown preset {name!r}; known: {', '.join(PRESET_NAMES)}") from None
    return ctor(**kwargs, name=name)


def as_shape(shape: Shape | str) -> Shape:
    """A `Shape` from a Shape or a preset name.

    Raises:
        ValueError: for an unknown preset name.
        TypeError: for anything else.
    """
    if isinstance(shape, Shape):
        return shape
    if isinstance(shape, str):
        return preset(shape)
    raise TypeError(f"shape: expected a pushrs.shapes.Shape or a preset name, got {type(shape)}")
