"""Physical parameters of the push world: one named, documented, settable dataclass."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from typing_extensions import Self

__all__ = ["PhysicsParams"]


class DictFields:
    """`replace`, `to_dict` and `from_dict` for the frozen settings dataclasses of the world.

    Tuples become JSON lists in `to_dict` and lists become tuples again in `from_dict`.
    """

    def replace(self, **changes: Any) -> Self:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict of all fields."""
        return {k: (list(v) if isinstance(v, tuple) else v)
                for k, v in dataclasses.asdict(self).items()}  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Self:
        """Rebuild from `to_dict()`; unknown keys raise ValueError naming them."""
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"d: unknown {cls.__name__} fields {sorted(unknown)}")
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})

_SOLVERS = ("Newton", "CG", "PGS")
_CONES = ("elliptic", "pyramidal")
_INTEGRATORS = ("implicitfast", "implicit", "Euler", "RK4")


@dataclass(frozen=True)
class PhysicsParams(DictFields):
    """MuJoCo and arm parameters of the push world (SI units). See docs/world.md for the tuning.

    Attributes:
        timestep: physics step in seconds. 2 ms resolves 5 mm sheets and the arm's servo loop.
        integrator: MuJoCo integrator; "implicitfast" integrates the actuators' damping implicitly,
            which keeps the stiff position servos stable.
        solver: MuJoCo constraint solver ("Newton", "CG", "PGS").
        iterations: maximum solver iterations per step.
        ls_iterations: maximum line-search iterations per solver iteration.
        tolerance: solver tolerance (early exit).
        noslip_iterations: extra no-slip iterations (0 = off); removes residual creep of resting
            objects at some cost.
        cone: friction cone, "elliptic" (accurate) or "pyramidal".
        impratio: frictional-to-normal impedance ratio (> 1 makes friction harder, less creep).
        gravity: magnitude of gravity in m/s^2, pointing along world -z.
        table_friction: sliding friction of the object on the table.
        finger_friction: sliding friction between the fingertip and the object.
        torsional_friction: torsional friction of the object on the table (condim 4 stops spinning
            on a point contact).
        object_density: object density in kg/m^3 (card-like ~400); used when `object_mass` is None.
        object_mass: total object mass in kg, or None to use `object_density`.
        object_com_offset: (3,) shift in metres, in the object frame, of the object's centre of
            mass from where its uniform density puts it (inertia about the centre unchanged).
        contact_solref: MuJoCo solref (time constant in s, damping ratio) of the object's contacts.
        contact_solimp: MuJoCo solimp of the object's contacts.
        finger_radius: radius of the fingertip sphere in metres.
        actuator_kp: position-servo stiffness of every arm joint in N m / rad.
        actuator_dampratio: position-servo damping as a ratio of critical damping.
        joint_armature: added rotor inertia of every arm joint in kg m^2 (steadies the servos).
        arm_gravity_compensation: whether arm links are gravity-compensated (no servo sag).
    """

    timestep: float = 0.002
    integrator: str = "implicitfast"
    solver: str = "Newton"
    iterations: int = 50
    ls_iterations: int = 20
    tolerance: float = 1e-8
    noslip_iterations: int = 0
    cone: str = "elliptic"
    impratio: float = 10.0
    gravity: float = 9.81
    table_friction: float = 0.5
    finger_friction: float = 0.3
    torsional_friction: float = 0.005
    object_density: float = 400.0
    object_mass: float | None = None
    object_com_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    contact_solref: tuple[float, float] = (0.02, 1.0)
    contact_solimp: tuple[float, float, float, float, float] = (0.9, 0.95, 0.001, 0.5, 2.0)
    finger_radius: float = 0.015
    actuator_kp: float = 2000.0
    actuator_dampratio: float = 1.0
    joint_armature: float = 0.05
    arm_gravity_compensation: bool = True

    def __post_init__(self) -> None:
        positive = ("timestep", "tolerance", "impratio", "object_density", "finger_radius",
                    "actuator_kp")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a positive number, got {v!r}")
        nonneg = ("gravity", "table_friction", "finger_friction", "torsional_friction",
                  "actuator_dampratio", "joint_armature")
        for name in nonneg:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be a non-negative number, got {v!r}")
        for name in ("iterations", "ls_iterations"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)!r}")
        if int(self.noslip_iterations) < 0:
            raise ValueError(f"noslip_iterations: must be >= 0, got {self.noslip_iterations!r}")
        if self.object_mass is not None and not (self.object_mass > 0):
            raise ValueError(f"object_mass: must be positive or None, got {self.object_mass!r}")
        if self.solver not in _SOLVERS:
            raise ValueError(f"solver: expected one of {_SOLVERS}, got {self.solver!r}")
        if self.cone not in _CONES:
            raise ValueError(f"cone: expected one of {_CONES}, got {self.cone!r}")
        if self.integrator not in _INTEGRATORS:
            raise ValueError(f"integrator: expected one of {_INTEGRATORS}, got {self.integrator!r}")
        if len(self.contact_solref) != 2:
            raise ValueError(f"contact_solref: expected 2 numbers, got {self.contact_solref!r}")
        if len(self.contact_solimp) != 5:
            raise ValueError(f"contact_solimp: expected 5 numbers, got {self.contact_solimp!r}")
        com = tuple(float(x) for x in self.object_com_offset)
        if len(com) != 3 or not all(math.isfinite(x) for x in com):
            raise ValueError(f"object_com_offset: expected 3 finite numbers, got "
                             f"{self.object_com_offset!r}")
        object.__setattr__(self, "object_com_offset", com)
        object.__setattr__(self, "contact_solref", tuple(float(x) for x in self.contact_solref))
        object.__setattr__(self, "contact_solimp", tuple(float(x) for x in self.contact_solimp))
