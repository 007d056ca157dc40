"""What the arm pushes with: a sphere fingertip, a vertical rod, two rods side by side, or a plate.

A `Pusher` is a value (frozen, hashable, JSON-able through `to_dict` / `from_dict`, and written
as a short spec `"rod:0.005,0.1"` on the command line, `parse`). Its geometry is given in the
*pusher frame* P, whose pose is what a `pushrs.Trial` records as `finger_pose` A_t; the origin is
the pusher's *working point*, the point the arm's inverse kinematics puts on the commanded path.

| pusher | `pushrs.pushers.` | geometry in the pusher frame | working point | frame axes |
|---|---|---|---|---|
| sphere | `sphere(radius)` | a sphere of `radius` at the origin | its centre | the fingertip's (docs/world.md): z along the finger towards the tip |
| rod | `rod(radius, length)` | a capsule of `radius` around the segment from the origin to `length` along -z | the centre of its lower end cap | z down the rod's axis (world down), x horizontal, away from the arm's base |
| plate | `plate(width, thickness)` | a box `thickness` along x, `width` along y and z, centred on the origin | its centre | x the face normal (horizontal, away from the base), z world down |
| two rods | `two_rods(radius, spacing, length)` | two rods (capsules as `rod`'s) whose lower end caps' centres are at -`spacing`/2 and +`spacing`/2 along y | the midpoint of their lower end caps' centres | x across the rods' line (the push, away from the base), y along it, z world down |

The push world (`pushrs.sim`) carries the rod vertical and the plate upright, facing away from
the arm's base (docs/world.md). Only a plate's orientation changes what it touches in a way the
representation must see (its yaw, `Pusher.feature_axes`): a sphere has none that matters and a
vertical rod's spin about its own axis changes nothing. Two rods are a rigid pair whose yaw
matters as a plate's does (the line through them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from pushrs.rotations import quat_to_mat

__all__ = [
    "DEFAULT",
    "KINDS",
    "Pusher",
    "from_dict",
    "parse",
    "plate",
    "rod",
    "sphere",
    "two_rods",
]

#: Pusher kinds and the names of their sizes, in the order a spec lists them.
KINDS: dict[str, tuple[str, ...]] = {
    "sphere": ("radius",),
    "rod": ("radius", "length"),
    "plate": ("width", "thickness"),
    "two_rods": ("radius", "spacing", "length"),
}


#: Largest pusher size (m), that of the largest object (`pushrs.shapes.MAX_SIZE`).
MAX_SIZE = 10.0


def _size(kind: str, name: str, value: Any) -> float:
    try:
        if isinstance(value, (bool, np.bool_)):  # float(True) is 1.0: not a size
            raise TypeError(value)
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: {kind} {name} must be a number in metres, got {value!r}") from None
    if not (math.isfinite(v) and 0 < v <= MAX_SIZE):
        raise ValueError(f"{name}: {kind} {name} must be a positive finite number in metres, "
                         f"got {v!r} (at most {MAX_SIZE:g})")
    return v


@dataclass(frozen=True)
class Pusher:
    """A pusher's kind and sizes (metres). Build one with `sphere`, `rod`, `plate`, `two_rods` or
    `parse`.

    Attributes:
        kind: "sphere", "rod", "plate" or "two_rods".
        sizes: the sizes named by `KINDS[kind]`: (radius,), (radius, length), (width, thickness)
            or (radius, spacing, length).

    Raises:
        ValueError: naming the size, for an unknown kind, a wrong number of sizes, a size that
            is not a positive finite number, or two rods that overlap (spacing at most twice the
            radius).
    """

    kind: str
    sizes: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind: unknown pusher kind {self.kind!r}; expected one of "
                             f"{', '.join(KINDS)}")
        names = KINDS[self.kind]
        sizes = tuple(self.sizes)
        if len(sizes) != len(names):
            raise ValueError(f"sizes: a {self.kind} takes {len(names)} sizes "
                             f"({', '.join(names)}), got {len(sizes)}")
        object.__setattr__(self, "sizes",
                           tuple(_size(self.kind, n, v) for n, v in zip(names, sizes)))
        if self.kind == "two_rods" and not self.sizes[1] > 2 * self.sizes[0]:
            raise ValueError(f"spacing: two rods of radius {self.sizes[0]!r} m must be more than "
                             f"twice that apart, centre to centre, got {self.sizes[1]!r}")

    # ------------------------------------------------------------------ sizes by name
    @property
    def params(self) -> dict[str, float]:
        """The sizes by name, e.g. {"radius": 0.005, "length": 0.1}."""
        return dict(zip(KINDS[self.kind], self.sizes))

    @property
    def radius(self) -> float | None:
        """Radius of a sphere or rod (of each of two rods) in metres; None for a plate."""
        return self.params.get("radius")

    @property
    def spec(self) -> str:
        """The command-line spec, e.g. "rod:0.005,0.1" (`parse(p.spec) == p`)."""
        return f"{self.kind}:" + ",".join(repr(v) for v in self.sizes)

    def __str__(self) -> str:
        return f"{self.kind}(" + ", ".join(f"{k}={v!r}" for k, v in self.params.items()) + ")"

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict: {"kind": ..., and each size by name}."""
        return {"kind": self.kind, **self.params}

    # ------------------------------------------------------------------ geometry
    @property
    def below(self) -> float:
        """How far (m) the pusher reaches below its working point when carried upright."""
        if self.kind == "plate":
            return self.sizes[0] / 2
        return self.sizes[0]

    @property
    def above(self) -> float:
        """How far (m) the pusher reaches above its working point when carried upright."""
        if self.kind in ("rod", "two_rods"):
            return self.sizes[-1] + self.sizes[0]
        return self.below

    @property
    def core_length(self) -> float | None:
        """A sphere or rod is the set of points within `radius` of a segment from the origin to
        `core_length` along the frame's -z (0 for a sphere), each of two rods of one from its
        `rod_bases` point; None for a plate."""
        return {"sphere": 0.0, "rod": self.sizes[-1], "two_rods": self.sizes[-1]}.get(self.kind)

    @property
    def rod_bases(self) -> np.ndarray | None:
        """(K, 3) in the pusher frame, the points where each of a sphere's, rod's or two rods'
        core segments starts (the origin; two rods' at -+ spacing / 2 along y); None for a
        plate."""
        if self.kind == "plate":
            return None
        if self.kind == "two_rods":
            half = self.sizes[1] / 2
            return np.array([[0.0, -half, 0.0], [0.0, half, 0.0]])
        return np.zeros((1, 3))

    @property
    def feature_axes(self) -> tuple[int, ...]:
        """Axes (0 = x, 1 = y, 2 = z) of the pusher frame whose direction in the object frame
        the "gravity" representation adds to the global expert's conditioning (pushrs.features):
        none for a sphere or a vertical rod (whose axis is world down, already there as world up),
        the face normal x for a plate or two rods (their yaw relative to the object)."""
        return (0,) if self.kind in ("plate", "two_rods") else ()

    def mjcf_geom(self, name: str, attrs: str = "", pose: Any = None) -> str:
        """The MJCF `<geom>` of this pusher for the body that carries it (two rods: two
        geoms, `name` and `name_1`).

        Args:
            name: the geom's name.
            attrs: more attributes, e.g. 'contype="2" conaffinity="2"'.
            pose: (7,) [x, y, z, qw, qx, qy, qz] the pusher frame in the body's frame (default:
                the body's own frame).
        """
        k, s = self.kind, self.sizes
        if k == "two_rods":
            pose = np.r_[0.0, 0, 0, 1, 0, 0, 0] if pose is None else np.asarray(pose, float)
            rot = quat_to_mat(pose[3:])
            one = Pusher("rod", (s[0], s[2]))
            return "\n".join(
                one.mjcf_geom(name if i == 0 else f"{name}_{i}", attrs,
                              np.r_[pose[:3] + rot @ base, pose[3:]])
                for i, base in enumerate(self.rod_bases))
        centre = np.array([0.0, 0.0, -s[1] / 2 if k == "rod" else 0.0])
        place = ""
        if pose is not None:
            pose = np.asarray(pose, dtype=np.float64)
            centre = pose[:3] + quat_to_mat(pose[3:]) @ centre
            place = f' quat="{_fmt(pose[3:])}"' if k != "sphere" else ""
        if pose is not None or k == "rod":
            place = f' pos="{_fmt(centre)}"' + place
        if k == "sphere":
            geom = f'type="sphere" size="{s[0]!r}"'
        elif k == "rod":  # a capsule's half-length is along its local z: the rod's axis
            geom = f'type="capsule" size="{s[0]!r} {s[1] / 2!r}"'
        else:
            geom = f'type="box" size="{s[1] / 2!r} {s[0] / 2!r} {s[0] / 2!r}"'
        return f'<geom name="{name}" {geom}{place} {attrs}/>'

    def mjcf_site(self, name: str, margin: float, pose: Any = None, attrs: str = "") -> str:
        """An MJCF `<site>` of the pusher's geometry grown by `margin` metres (a touch sensor's
        volume), placed like `mjcf_geom`."""
        k, s = self.kind, self.sizes
        if k == "two_rods":  # one box round both rods, grown by margin
            pose = np.r_[0.0, 0, 0, 1, 0, 0, 0] if pose is None else np.asarray(pose, float)
            centre = pose[:3] + quat_to_mat(pose[3:]) @ np.array([0.0, 0.0, -s[2] / 2])
            half = (s[0] + margin, s[1] / 2 + s[0] + margin, s[2] / 2 + s[0] + margin)
            return (f'<site name="{name}" type="box" size="{_fmt(half)}" pos="{_fmt(centre)}" '
                    f'quat="{_fmt(pose[3:])}" {attrs}/>')
        if k == "plate":
            grown = (s[0] + 2 * margin, s[1] + 2 * margin)
        else:
            grown = (s[0] + margin, *s[1:])
        geom = Pusher(k, grown).mjcf_geom(name, attrs, pose)
        return geom.replace("<geom ", "<site ", 1)


def _fmt(v: Any) -> str:
    return " ".join(repr(float(x)) for x in v)


def sphere(radius: float) -> Pusher:
    """A sphere fingertip of `radius` metres (the push world's default is 1.5 cm)."""
    return Pusher("sphere", (radius,))


def rod(radius: float, length: float) -> Pusher:
    """A vertical rod: a capsule of `radius` whose axis runs `length` metres up from the centre
    of its lower end cap (the working point); it reaches `radius` below that point."""
    return Pusher("rod", (radius, length))


def plate(width: float, thickness: float) -> Pusher:
    """A flat upright plate, `width` x `width` metres, `thickness` thick along its face normal."""
    return Pusher("plate", (width, thickness))


def two_rods(radius: float, spacing: float, length: float = 0.05) -> Pusher:
    """Two vertical rods side by side, each a `rod(radius, length)`, their axes `spacing`
    metres apart (centre to centre) along the pusher frame's y, the working point midway
    between their lower end caps' centres (J. Zhou's rig: `two_rods(0.0025, 0.018)`). The
    length only sets how far the rods reach above the working point."""
    return Pusher("two_rods", (radius, spacing, length))


#: The push world's finger: today's 1.5 cm sphere (`PhysicsParams.finger_radius`).
DEFAULT = sphere(0.015)


def parse(spec: str) -> Pusher:
    """A pusher from a spec "kind:size,size", e.g. "sphere:0.015", "rod:0.005,0.1",
    "plate:0.06,0.01", "two_rods:0.0025,0.018,0.05" (metres; sizes in the order of `KINDS`).

    Raises:
        ValueError: one line naming the spec, for an unknown kind, a wrong number of sizes, or a
            size that is not a positive finite number.
    """
    if not isinstance(spec, str):
        raise TypeError(f"pusher: expected a spec like 'rod:0.005,0.1', got {spec!r}")
    kind, sep, rest = spec.strip().partition(":")
    kind = kind.strip().lower()
    if kind not in KINDS:
        raise ValueError(f"pusher {spec!r}: unknown kind {kind!r}; expected one of "
                         + ", ".join(f"{k}:{','.join(v)}" for k, v in KINDS.items()))
    names = KINDS[kind]
    parts = [p.strip() for p in rest.split(",")] if sep and rest.strip() else []
    if len(parts) != len(names):
        raise ValueError(f"pusher {spec!r}: a {kind} takes {len(names)} sizes in metres "
                         f"({kind}:{','.join(names)}), got {len(parts)}")
    try:
        return Pusher(kind, tuple(parts))
    except ValueError as exc:
        raise ValueError(f"pusher {spec!r}: {str(exc).split(': ', 1)[1]}") from None


def from_dict(d: dict[str, Any]) -> Pusher:
    """Rebuild a pusher from `Pusher.to_dict()`.

    Raises:
        ValueError: naming the pusher, for a missing kind or size, an unknown kind or key, or a
            bad size.
    """
    if not isinstance(d, dict) or "kind" not in d:
        raise ValueError(f"pusher: expected a dict with a 'kind', got {d!r}")
    kind = d["kind"]
    if kind not in KINDS:
        raise ValueError(f"pusher: unknown kind {kind!r}; expected one of {', '.join(KINDS)}")
    names = KINDS[kind]
    extra = sorted(set(d) - {"kind", *names})
    missing = [n for n in names if n not in d]
    if extra or missing:
        raise ValueError(f"pusher: a {kind} has sizes {', '.join(names)}; "
                         f"missing {missing}, unknown {extra}")
    return Pusher(kind, tuple(d[n] for n in names))
