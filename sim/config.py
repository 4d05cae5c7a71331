"""Frozen configuration of the simulated task: the arm, the object and the obstacles."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal, get_args

from sim.errors import SimError
from sim.geometry import SpiralParams
from sim.workspace import Workspace

Shape = Literal["cylinder", "triangle", "square", "hexagon", "star"]
SHAPES: tuple[str, ...] = get_args(Shape)
Mount = Literal["block", "face"]
MOUNTS: tuple[str, ...] = get_args(Mount)
LEGACY_MOUNT: Mount = "block"
"""The mount of every config stored before ``SimConfig.mount`` existed (datasets, plans, checkpoints)."""
OBJECT_SIZE_RANGE_M = (0.010, 0.080)
"""Allowed object sizes [m]: 10–80 mm, the range the studies use and the arm can close around."""


@dataclass(frozen=True)
class ObjectSpec:
    """The object to grasp: a vertical cylinder or prism standing on the table.

    Attributes:
        shape: One of ``SHAPES``.
        size_m: Diameter of the cylinder, or of the prism's circumscribed circle [m], 0.01–0.08.
    """

    shape: Shape = "cylinder"
    size_m: float = 0.030

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise SimError(f"unknown object shape {self.shape!r}; allowed: {', '.join(SHAPES)}")
        lo, hi = OBJECT_SIZE_RANGE_M
        if not (isinstance(self.size_m, (int, float)) and math.isfinite(self.size_m)):
            raise SimError(f"object size must be a number in m, got {self.size_m!r}")
        if self.size_m <= 0:
            raise SimError(f"object size must be > 0 m (allowed {lo}..{hi} m), got {self.size_m}")
        if not (lo - 1e-12 <= self.size_m <= hi + 1e-12):
            raise SimError(f"object size must be in {lo}..{hi} m, got {self.size_m}")

    @classmethod
    def parse(cls, text: str) -> ObjectSpec:
        """Parse ``"shape:size_m"`` (e.g. ``"cylinder:0.03"``) or a bare shape name."""
        shape, _, size = text.strip().partition(":")
        if not size:
            return cls(shape=shape)  # type: ignore[arg-type]
        try:
            size_m = float(size)
        except ValueError:
            raise SimError(f"object size {size!r} is not a number; write e.g. cylinder:0.03") from None
        return cls(shape=shape, size_m=size_m)  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form: ``{"shape": ..., "size": ...}`` (size in m)."""
        return {"shape": self.shape, "size": self.size_m}


@dataclass(frozen=True)
class Obstacle:
    """A fixed obstacle standing on the table.

    Attributes:
        kind: ``"box"`` or ``"cylinder"``.
        x_m, z_m: Centre on the table [m].
        size_m: Box side length or cylinder diameter [m].
        yaw_rad: Box rotation about the table normal [rad].
    """

    kind: Literal["box", "cylinder"] = "cylinder"
    x_m: float = 0.0
    z_m: float = 0.0
    size_m: float = 0.03
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("box", "cylinder"):
            raise SimError(f"unknown obstacle kind {self.kind!r}; allowed: box, cylinder")
        vals = (self.x_m, self.z_m, self.size_m, self.yaw_rad)
        if not all(math.isfinite(v) for v in vals):
            raise SimError(f"obstacle fields must be finite numbers, got {vals}")
        if not (0 < self.size_m <= 0.3):
            raise SimError(f"obstacle size must be in (0, 0.3] m, got {self.size_m}")


@dataclass(frozen=True)
class SimConfig:
    """Everything that defines the simulated SpiRob task; defaults are the project's paper values.

    Attributes:
        spiral: Geometry of the arm (24 units, 0.464 m).
        f_max_n: Largest tendon tension [N]; ctrl of each tendon actuator is in [0, f_max_n].
        k_base_nm: Stiffness of the base joint [N·m/rad].
        k_taper_exp: Stiffness tapers as s^p toward the tip, s = γ^(−units from base); p = 3
            is the bending-stiffness scaling EI/l of a self-similar unit.
        omega_cap_rad_s: Each joint gets armature so its natural frequency is at most this
            (the base-to-tip inertia ratio of ~2400:1 otherwise makes dt = 2 ms unstable).
        damping_ratio: Per-joint damping ratio ζ on the joint's effective inertia.
        joint_limit_rad: Bend limit per joint [rad]: just below Δθ, where the V-gaps close.
        density_kg_m3: Material density (TPU) [kg/m³].
        fill: Fraction of a unit's bounding box that is material.
        friction: Coulomb friction coefficient of the robot on the table and on the object (and
            obstacles); the paper's nominal 0.10.
        object_mass_kg: Mass of the object when released for the caging test [kg].
        object_height_m: Height of the object above the table [m].
        timestep_s: Physics timestep [s].
        hold_s: After a force function ends its last value is held this long before the grasp is
            judged, so the arm settles (ζ = 0.5 at ≤ 20 rad/s settles in ≈ 0.4 s).
        init_noise_rad: Std of Gaussian noise on the initial joint angles drawn from the reset seed.
        tendon_friction: Capstan friction μ of each cable in the units' holes [1/rad]: the tension
            reaching unit i is F·exp(−μ·Σ_{j<i}|q_j|) (:mod:`sim.capstan`); 0 is MuJoCo's
            frictionless tendon, the default chosen by R_val coverage (docs/adapt.md).
        tendon_stick_slip: With ``tendon_friction`` > 0, make the cable friction stick-slip with
            memory (:mod:`sim.capstan`): each segment's tension stays where it was while it lies
            inside the capstan band [T_{i−1}·e^(−μ|q_{i−1}|), T_{i−1}·e^(+μ|q_{i−1}|)] and slides with
            the band's edge otherwise, so a tendon pulled in decays toward the tip and a tendon let
            out keeps its distal tension. False (default): the tension always decays toward the tip.
        mount: What the base unit is hinged to. ``"block"``: a box 2 mm below the base hinge and
            wider than the first unit, whose corner stops the base hinge at about 3.3° under any
            tension (the model every number before 2026-12-18 was measured with); ``"face"``: the
            mount ends in a unit's distal face, a roof whose two sides fall at Δθ from the hinge, so
            the base turns to its joint limit like every other hinge (docs/design.md, "The mount").
        motor_tau_s: Time constant of each tendon's tension following its command [s]: a
            first-order lag (MuJoCo actuator dynamics ``filterexact``), as a winch motor that
            cannot step its pull; 0 (default) applies each commanded tension at once.
        workspace: R_val, where targets may lie.
    """

    spiral: SpiralParams = field(default_factory=SpiralParams)
    f_max_n: float = 15.0
    k_base_nm: float = 0.5
    k_taper_exp: float = 3.0
    omega_cap_rad_s: float = 20.0
    damping_ratio: float = 0.5
    joint_limit_rad: float = math.radians(29.0)
    density_kg_m3: float = 1200.0
    fill: float = 0.75
    friction: float = 0.10
    object_mass_kg: float = 0.05
    object_height_m: float = 0.10
    timestep_s: float = 0.002
    hold_s: float = 1.0
    init_noise_rad: float = 0.0
    tendon_friction: float = 0.0
    tendon_stick_slip: bool = False
    mount: Mount = "block"
    motor_tau_s: float = 0.0
    workspace: Workspace = field(default_factory=Workspace)

    def __post_init__(self) -> None:
        checks = {
            "f_max_n": (self.f_max_n, 0.1, 200.0),
            "k_base_nm": (self.k_base_nm, 1e-4, 100.0),
            "k_taper_exp": (self.k_taper_exp, 0.0, 6.0),
            "omega_cap_rad_s": (self.omega_cap_rad_s, 1.0, 500.0),
            "damping_ratio": (self.damping_ratio, 0.0, 10.0),
            "joint_limit_rad": (self.joint_limit_rad, 0.01, self.spiral.dtheta_rad),
            "density_kg_m3": (self.density_kg_m3, 1.0, 20000.0),
            "fill": (self.fill, 0.01, 1.0),
            "friction": (self.friction, 0.0, 2.0),
            "object_mass_kg": (self.object_mass_kg, 1e-4, 10.0),
            "object_height_m": (self.object_height_m, 0.005, 1.0),
            "timestep_s": (self.timestep_s, 1e-5, 0.005),
            "hold_s": (self.hold_s, 0.0, 60.0),
            "init_noise_rad": (self.init_noise_rad, 0.0, 0.5),
            "tendon_friction": (self.tendon_friction, 0.0, 1.0),
            "motor_tau_s": (self.motor_tau_s, 0.0, 2.0),
        }
        if self.motor_tau_s > 0 and self.tendon_friction > 0:
            raise SimError("SimConfig.motor_tau_s > 0 with tendon_friction > 0 is not supported: the cable-friction "
                           "loop applies the commanded tension directly; use one of the two")
        if not isinstance(self.tendon_stick_slip, bool):
            raise SimError(f"SimConfig.tendon_stick_slip must be true or false, got {self.tendon_stick_slip!r}")
        if self.tendon_stick_slip and self.tendon_friction <= 0:
            raise SimError("SimConfig.tendon_stick_slip needs tendon_friction > 0: without friction a cable "
                           "has no band to stick in")
        if self.mount not in MOUNTS:
            raise SimError(f"SimConfig.mount must be one of {', '.join(MOUNTS)}, got {self.mount!r}")
        for name, (val, lo, hi) in checks.items():
            if not (isinstance(val, (int, float)) and math.isfinite(val) and lo <= val <= hi):
                raise SimError(f"SimConfig.{name} must be in [{lo}, {hi}], got {val!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready nested dict (for dataset env_args and checkpoints)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SimConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error. A dict without ``mount`` was stored
        before the field existed, with the block mount (:data:`LEGACY_MOUNT`)."""
        d = dict(d)
        d.setdefault("mount", LEGACY_MOUNT)
        try:
            spiral = SpiralParams(**d.pop("spiral", {}))
            workspace = Workspace(**d.pop("workspace", {}))
            return cls(spiral=spiral, workspace=workspace, **d)
        except TypeError as e:
            raise SimError(f"bad SimConfig dict: {e}") from None


PHYSICS_PRESETS: dict[str, dict[str, Any]] = {
    "nominal": {},
    # What carries over from the published system identification of a printed SpiRob
    # (arben24/spirob-mjlab-sysid; docs/design.md, "The hardware-fit physics"): its ring-down damping
    # ratio ζ ≈ 0.13 (dimensionless), and a base that turns as the hardware's does. Its stiffness
    # profile (hardly tapering, k ∝ s^0.3 here) is that print's, and on this arm it cannot wrap an
    # object at all (measured: 0 of 10 band targets), so the nominal s³ taper stays.
    "hardware-fit": {"damping_ratio": 0.13, "mount": "face"},
}
"""Named physics: the fields each one sets on :class:`SimConfig` (the rest keep their defaults)."""


def physics_preset(name: str, base: SimConfig | None = None) -> SimConfig:
    """``base`` (default: the nominal :class:`SimConfig`) with preset ``name``'s fields set."""
    if name not in PHYSICS_PRESETS:
        raise SimError(f"unknown physics {name!r}; choose one of {', '.join(PHYSICS_PRESETS)}")
    return replace(base or SimConfig(), **PHYSICS_PRESETS[name])
