"""Parallel-jaw gripper geometry as the detector and the simulator see it.

Axes of a grasp: the *closing axis* joins the two fingers; the *jaw axis* runs along the finger pads
(the pads' width); the *approach axis* points from the gripper into the scene.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from ._validate import finite_real
from .camera import read_json
from .errors import InputError

__all__ = ["PRESETS", "Gripper", "load_gripper"]


@dataclass(frozen=True)
class Gripper:
    """Finger geometry in metres.

    Attributes:
        max_opening: largest distance between the inner pad faces.
        finger_width: pad extent along the jaw axis.
        finger_thickness: finger extent along the closing axis.
        finger_depth: how far the fingertips can reach below the grasped top surface (usable pad length).
        min_depth: the shallowest acceptable grasp depth below the top surface (a pinch needs some pad).
        clearance: extra opening beyond the object width when approaching (each side gets half).
        max_force: squeeze force in newtons (used by the simulator).
        name: preset name or "custom".
    """

    max_opening: float = 0.085
    finger_width: float = 0.022
    finger_thickness: float = 0.012
    finger_depth: float = 0.040
    min_depth: float = 0.005
    clearance: float = 0.016
    max_force: float = 60.0
    name: str = "robotiq-2f85"

    def __post_init__(self) -> None:
        for field in (
            "max_opening",
            "finger_width",
            "finger_thickness",
            "finger_depth",
            "min_depth",
            "clearance",
            "max_force",
        ):
            val = getattr(self, field)
            if finite_real(val) is None:
                raise InputError(f"gripper '{field}' must be a finite number, got {val!r}")
            if val < 0 or (val == 0 and field not in ("min_depth", "clearance")):
                raise InputError(f"gripper '{field}' must be positive, got {val}")
            object.__setattr__(self, field, float(val))
        if not isinstance(self.name, str) or len(self.name) > 200:
            raise InputError(f"gripper 'name' must be a short string, got {self.name!r}")
        if self.max_opening > 1.0 or self.finger_width > 0.5 or self.finger_thickness > 0.5 or self.finger_depth > 1.0:
            raise InputError("gripper dimensions larger than a metre are not plausible; give metres, not mm")
        if self.min_depth >= self.finger_depth:
            raise InputError(
                f"gripper min_depth {self.min_depth} must be smaller than finger_depth {self.finger_depth}"
            )

    @property
    def finger_length(self) -> float:
        """Fingertip to palm underside (m): the usable depth plus a 10 mm margin."""
        return self.finger_depth + 0.010

    @property
    def palm_size(self) -> tuple[float, float]:
        """Palm footprint (m) along the closing axis and the jaw axis: it spans the fully open fingers."""
        return (self.max_opening + 2.0 * self.finger_thickness + 0.010, max(self.finger_width + 0.020, 0.040))

    def to_dict(self) -> dict[str, float | str]:
        return asdict(self)


PRESETS: dict[str, Gripper] = {
    # Robotiq 2F-85: 85 mm stroke, 22 mm wide silicone pads, ~40 mm usable finger length.
    "robotiq-2f85": Gripper(),
    # Franka Emika Hand: 80 mm stroke, ~20 mm pads, ~45 mm finger length.
    "franka-hand": Gripper(
        max_opening=0.080,
        finger_width=0.020,
        finger_thickness=0.011,
        finger_depth=0.045,
        max_force=70.0,
        name="franka-hand",
    ),
}


def load_gripper(spec: str | Path) -> Gripper:
    """A preset name (``robotiq-2f85``, ``franka-hand``) or a JSON file with the Gripper fields in metres.

    Raises:
        InputError: unknown preset, unreadable file, invalid JSON, unknown or invalid field.
    """
    s = str(spec)
    if s in PRESETS:
        return PRESETS[s]
    p = Path(s)
    try:
        exists = p.exists()
    except (OSError, ValueError):
        exists = False
    if not exists:
        raise InputError(f"{s}: not a gripper preset ({', '.join(PRESETS)}) nor an existing file")
    d = read_json(p, "gripper")
    if not isinstance(d, dict):
        raise InputError(f"{p}: gripper must be a JSON object")
    allowed = set(Gripper.__dataclass_fields__)
    unknown = set(d) - allowed
    if unknown:
        raise InputError(f"{p}: unknown gripper field(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    required = {"max_opening", "finger_width", "finger_thickness", "finger_depth"}
    missing = required - set(d)
    if missing:
        raise InputError(f"{p}: gripper lacks field(s) {sorted(missing)}")
    d.setdefault("name", "custom")
    try:
        return Gripper(**d)
    except InputError as exc:
        raise InputError(f"{p}: {exc}") from None
