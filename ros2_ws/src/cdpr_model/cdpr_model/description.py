"""Robot description: load and validate a CDPR description YAML once.

The description is the single source of truth for the robot's parameters (exit points A_i,
platform anchors b_i, mass, inertia, tension limits, optional pulley radius). Every node loads it
through :func:`load_description`, which stops with a :class:`DescriptionError` naming the field
and the fix when the file is invalid.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

GRAVITY = 9.81  # m/s^2, docs/design.md §2
DEFAULT_CABLE_STIFFNESS_EA = 1.0e5  # N, axial stiffness E A of a cable when the description gives none


class DescriptionError(ValueError):
    """An invalid robot description or scenario; the message names the field and the fix."""


@dataclass(frozen=True)
class RobotDescription:
    """Validated parameters of a suspended CDPR (SI units).

    exit_points: (m, 3) pulley exit points A_i in the world frame [m].
    anchors: (m, 3) platform anchor points b_i in the platform frame [m].
    mass: platform mass [kg]. inertia: (3, 3) body-frame inertia about the reference point [kg m^2].
    tension_min / tension_max: (m,) tension limits [N]. pulley_radius: swivel pulley radius [m]
    (only 0 = fixed exit points is accepted: the pulley geometry is not modelled). gravity: [m/s^2].
    cable_stiffness_ea: (m,) axial stiffness E A of each cable [N] (strain = tension / EA; default
    1e5 N, a 1.5-2 mm Dyneema-type cable); used by the sensing models and the state estimator only
    (the plant's dynamics keep the cables inelastic, docs/design.md §4).
    """

    name: str
    exit_points: np.ndarray
    anchors: np.ndarray
    mass: float
    inertia: np.ndarray
    tension_min: np.ndarray
    tension_max: np.ndarray
    pulley_radius: float = 0.0
    gravity: float = GRAVITY
    platform_box: np.ndarray = field(default_factory=lambda: np.array([0.28, 0.28, 0.20]))
    home_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    frame_bounds: np.ndarray = field(default_factory=lambda: np.zeros((3, 2)))
    source: str = ""
    cable_stiffness_ea: np.ndarray = field(default_factory=lambda: np.full(8, DEFAULT_CABLE_STIFFNESS_EA))
    # derived in __post_init__ (not constructor arguments): I_b^-1 and the row-major floats of I_b and
    # I_b^-1 for the scalar hot path of the dynamics
    inverse_inertia: np.ndarray = field(init=False, repr=False, compare=False)
    inertia_scalars: tuple[float, ...] = field(init=False, repr=False, compare=False)
    inverse_inertia_scalars: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "inverse_inertia", np.linalg.inv(self.inertia))
        # Row-major floats of I_b and I_b^-1 for the scalar hot path of the dynamics.
        object.__setattr__(self, "inertia_scalars", tuple(self.inertia.ravel().tolist()))
        object.__setattr__(self, "inverse_inertia_scalars", tuple(self.inverse_inertia.ravel().tolist()))

    @property
    def cable_count(self) -> int:
        """Number of cables m."""
        return int(self.exit_points.shape[0])

    @property
    def gravity_wrench(self) -> np.ndarray:
        """w_g = [0, 0, -m g, 0, 0, 0] [N, N m] (reference point = centre of mass)."""
        return np.array([0.0, 0.0, -self.mass * self.gravity, 0.0, 0.0, 0.0])

    def with_mass(self, mass: float) -> RobotDescription:
        """Copy with another platform mass (e.g. the plant's payload differs from the model)."""
        _require(mass > 0.0 and np.isfinite(mass), "mass", "must be a positive number of kg")
        from dataclasses import replace

        return replace(self, mass=float(mass))


def known_keys(
    data: object, known: Iterable[str], where: str, prefix: str = "", error: type[Exception] | None = None
) -> None:
    """Refuse unknown keys of a YAML mapping: a typo must not silently fall back to a default.

    The first unknown key (sorted) raises `error` (DescriptionError by default): "<where> field
    '<prefix><key>': unknown key; did you mean '<prefix><closest>'? (known: ...)", the closest
    valid key by difflib.get_close_matches. `prefix` is the section path, e.g. "obstacle.".
    One helper for every YAML loader (descriptions, scenarios, control/collision configs)."""
    if not isinstance(data, Mapping):
        return
    known = list(known)
    unknown = [k for k in data if k not in known]
    if unknown:
        name = sorted(map(str, unknown))[0]
        close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
        hint = f"did you mean '{prefix}{close[0]}'? " if close else ""
        raise (error or DescriptionError)(
            f"{where} field '{prefix}{name}': unknown key; {hint}(known: {', '.join(known)})"
        )


DESCRIPTION_KEYS = (
    "name",
    "frame",
    "exit_points",
    "anchors",
    "platform_box",
    "home_position",
    "home_orientation_deg",
    "assumed",
    "mass",
    "inertia",
    "inertia_diag",
    "tension_min",
    "tension_max",
    "pulley_radius",
    "gravity",
    "cable_stiffness_ea",
)


def _require(condition: bool, field_name: str, why: str) -> None:
    if not condition:
        raise DescriptionError(f"robot description field '{field_name}': {why}")


def _points(raw: Any, field_name: str) -> np.ndarray:
    try:
        arr = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        raise DescriptionError(
            f"robot description field '{field_name}': must be a list of [x, y, z] triples in metres"
        ) from None
    _require(
        arr.ndim == 2 and arr.shape[1] == 3, field_name, f"must be a list of [x, y, z] triples, got shape {arr.shape}"
    )
    _require(bool(np.all(np.isfinite(arr))), field_name, "contains a non-finite value")
    return arr


def _per_cable(raw: Any, m: int, field_name: str) -> np.ndarray:
    try:
        arr = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        raise DescriptionError(
            f"robot description field '{field_name}': must be a number or a list of {m} numbers (N)"
        ) from None
    if arr.ndim == 0:
        arr = np.full(m, float(arr))
    _require(arr.shape == (m,), field_name, f"must be a number or a list of {m} numbers, got {arr.shape}")
    _require(bool(np.all(np.isfinite(arr))), field_name, "contains a non-finite value")
    return arr


def description_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> RobotDescription:
    """Validate a parsed description mapping (fields as in config/craft.yaml)."""
    _require(isinstance(data, Mapping), "<root>", "the file must contain a mapping of fields")
    known_keys(data, DESCRIPTION_KEYS, "robot description")
    known_keys(
        data.get("assumed") or {}, [k for k in DESCRIPTION_KEYS if k != "assumed"], "robot description", "assumed."
    )
    known_keys(data.get("frame") or {}, ("x", "y", "z"), "robot description", "frame.")
    merged: dict[str, Any] = dict(data.get("assumed", {}) or {})
    merged.update({k: v for k, v in data.items() if k != "assumed"})
    for key in ("exit_points", "anchors", "mass", "tension_min", "tension_max"):
        _require(key in merged, key, "is missing")
    exit_points = _points(merged["exit_points"], "exit_points")
    anchors = _points(merged["anchors"], "anchors")
    m = exit_points.shape[0]
    _require(
        anchors.shape[0] == m,
        "anchors",
        f"has {anchors.shape[0]} anchors but exit_points has {m}; give one anchor per cable",
    )
    _require(m >= 6, "exit_points", f"a 6-DoF CDPR needs at least 6 cables, got {m}")
    mass = merged["mass"]
    _require(
        isinstance(mass, (int, float)) and np.isfinite(mass) and mass > 0,
        "mass",
        f"must be a positive number of kg, got {mass!r}",
    )
    if "inertia" in merged:
        inertia = np.asarray(merged["inertia"], dtype=float)
        _require(inertia.shape == (3, 3), "inertia", f"must be a 3x3 matrix in kg m^2, got shape {inertia.shape}")
    elif "inertia_diag" in merged:
        diag = np.asarray(merged["inertia_diag"], dtype=float)
        _require(diag.shape == (3,), "inertia_diag", "must be three numbers in kg m^2")
        inertia = np.diag(diag)
    else:
        raise DescriptionError("robot description field 'inertia': is missing (give 'inertia' 3x3 or 'inertia_diag')")
    _require(bool(np.all(np.isfinite(inertia))), "inertia", "contains a non-finite value")
    _require(bool(np.allclose(inertia, inertia.T, atol=1e-12)), "inertia", "must be symmetric")
    _require(bool(np.all(np.linalg.eigvalsh(inertia) > 0)), "inertia", "must be positive definite")
    t_min = _per_cable(merged["tension_min"], m, "tension_min")
    t_max = _per_cable(merged["tension_max"], m, "tension_max")
    _require(bool(np.all(t_min >= 0)), "tension_min", "must be >= 0 N (cables can only pull)")
    _require(bool(np.all(t_min < t_max)), "tension_min", "must be below tension_max for every cable")
    pulley = float(merged.get("pulley_radius", 0.0))
    _require(np.isfinite(pulley) and pulley >= 0, "pulley_radius", "must be >= 0 m (0 = fixed exit points)")
    # docs/design.md §5 makes the swivel-pulley exit geometry optional; this stack does not model it,
    # so a non-zero radius would silently be ignored: refuse it instead.
    _require(
        pulley == 0.0,
        "pulley_radius",
        "swivel-pulley exit geometry is not modelled by this stack; set 0 (fixed exit points A_i)",
    )
    gravity = float(merged.get("gravity", GRAVITY))
    _require(np.isfinite(gravity) and gravity >= 0, "gravity", "must be >= 0 m/s^2")
    stiffness = _per_cable(merged.get("cable_stiffness_ea", DEFAULT_CABLE_STIFFNESS_EA), m, "cable_stiffness_ea")
    _require(
        bool(np.all(stiffness > 0)),
        "cable_stiffness_ea",
        "must be > 0 N (axial stiffness E*A of each cable; the default is 1e5 N)",
    )
    frame = merged.get("frame") or {}
    bounds = np.array([frame.get(k, [0.0, 0.0]) for k in ("x", "y", "z")], dtype=float)
    return RobotDescription(
        name=str(merged.get("name", "cdpr")),
        exit_points=exit_points,
        anchors=anchors,
        mass=float(mass),
        inertia=inertia,
        tension_min=t_min,
        tension_max=t_max,
        pulley_radius=pulley,
        gravity=gravity,
        platform_box=np.asarray(merged.get("platform_box", [0.28, 0.28, 0.20]), dtype=float),
        home_position=np.asarray(merged.get("home_position", [0.0, 0.0, 0.0]), dtype=float),
        frame_bounds=bounds,
        source=source,
        cable_stiffness_ea=stiffness,
    )


def read_yaml(path: str | Path, what: str = "file") -> Any:
    """Parse a YAML file; a syntax error becomes a DescriptionError naming the file and line."""
    path = Path(path)
    if not path.is_file():
        raise DescriptionError(f"{what} '{path}': no such file")
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise DescriptionError(f"{what} '{path}': invalid YAML: {exc}") from None


def bundled_config(name: str) -> Path:
    """Path of a YAML file shipped in cdpr_model/config (e.g. 'craft.yaml', 'scenarios/reference.yaml')."""
    return Path(str(resources.files("cdpr_model") / "config" / name))


def load_description(path: str | Path | None = None) -> RobotDescription:
    """Load and validate a robot description YAML; None loads the bundled CRAFT description."""
    path = bundled_config("craft.yaml") if path in (None, "") else Path(path)
    return description_from_dict(read_yaml(path, "robot description"), source=str(path))
