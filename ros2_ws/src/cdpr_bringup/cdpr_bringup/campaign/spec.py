"""Campaign specification (YAML): what to sample and how many samples.

Every range is a list [low, high] (uniform); every choice a list of values (uniform). Errors name
the field and the fix. See campaigns/smoke.yaml for a commented example.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from cdpr_model.description import DescriptionError
from cdpr_sim.sensing import SENSING_MODES, sensing_config_from_dict

CONTROLLER_NAMES = ("res_iss_clf_qp", "clf_qp", "pid")


def _sensing(raw: Any) -> dict[str, dict[str, Any]]:
    """Sensing modes (cdpr_sim.sensing.SENSING_MODES) -> overrides of SensingConfig fields (the scenario's
    `sensing` section without mode and seed: the seed is the sample's)."""
    if not isinstance(raw, Mapping):
        raise _fail(
            "sensing",
            f"must map sensing modes ({', '.join(SENSING_MODES)}) to sensing fields, "
            "e.g. {ideal: {}, realistic: {encoder_noise_std: 5.0e-5}}",
        )
    out: dict[str, dict[str, Any]] = {}
    for mode, fields in raw.items():
        if mode not in SENSING_MODES:
            raise _fail(f"sensing.{mode}", f"unknown sensing mode; known: {', '.join(SENSING_MODES)}")
        fields = dict(fields or {})
        for key in ("mode", "seed"):
            if key in fields:
                raise _fail(
                    f"sensing.{mode}.{key}", "set by the campaign (the key's mode; the sample's seed): remove it"
                )
        try:
            sensing_config_from_dict({**fields, "mode": mode})
        except DescriptionError as exc:
            raise CampaignSpecError(
                str(exc).replace("scenario field 'sensing.", f"campaign field 'sensing.{mode}.")
            ) from None
        out[str(mode)] = fields
    return out


class CampaignSpecError(DescriptionError):
    """An invalid campaign YAML; the message names the field."""


def _fail(name: str, why: str) -> CampaignSpecError:
    return CampaignSpecError(f"campaign field '{name}': {why}")


def _range(raw: Any, name: str, low: float = float("-inf"), high: float = float("inf")) -> tuple[float, float]:
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        raw = [raw, raw]
    if (
        not isinstance(raw, (list, tuple))
        or len(raw) != 2
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in raw)
    ):
        raise _fail(name, f"must be a range [low, high] of numbers, got {raw!r}")
    a, b = float(raw[0]), float(raw[1])
    if not (low <= a <= b <= high):
        raise _fail(name, f"must satisfy {low:g} <= low <= high <= {high:g}, got [{a:g}, {b:g}]")
    return a, b


def _prob(raw: Any, name: str) -> float:
    if not isinstance(raw, (int, float)) or isinstance(raw, bool) or not 0.0 <= raw <= 1.0:
        raise _fail(name, f"must be a probability in [0, 1], got {raw!r}")
    return float(raw)


def _section(data: Mapping[str, Any], key: str, known: set[str]) -> dict[str, Any]:
    raw = data.get(key) or {}
    if not isinstance(raw, Mapping):
        raise _fail(key, "must be a mapping")
    unknown = set(raw) - known
    if unknown:
        raise _fail(f"{key}.{sorted(unknown)[0]}", f"unknown key; known: {', '.join(sorted(known))}")
    return dict(raw)


@dataclass(frozen=True)
class ObstacleDistribution:
    contact_probability: float = 0.8  # share of samples whose obstacle hits a cable
    cables: tuple[int, ...] = tuple(range(1, 9))
    radius: tuple[float, float] = (0.03, 0.08)  # m
    length: tuple[float, float] = (0.4, 0.8)  # m
    hit_time: tuple[float, float] = (1.0, 6.0)  # s, chosen first-contact time on the nominal path
    along_cable: tuple[float, float] = (0.3, 0.75)  # contact point: fraction of |A_i B_i| from A_i
    withdraw_probability: float = 0.5  # the arm withdraws after contact_duration
    contact_duration: tuple[float, float] = (0.5, 2.0)  # s
    withdraw_speed: tuple[float, float] = (0.2, 0.6)  # m/s
    miss_margin: float = 0.05  # m, clearance of every cable for a miss
    attempts: int = 40  # deterministic resamples of a placement


@dataclass(frozen=True)
class PushDistribution:
    probability: float = 0.0
    force: tuple[float, float] = (5.0, 30.0)  # N, magnitude; direction uniform on the sphere
    start_time: tuple[float, float] = (1.0, 5.0)  # s
    duration: tuple[float, float] = (0.3, 1.0)  # s (ramps = 20 % of it each)


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign; `raw` keeps the parsed YAML (shipped to the workers)."""

    name: str
    seed: int
    samples: int
    base_scenario: str
    duration: float | None
    obstacle: ObstacleDistribution
    push: PushDistribution
    payload: tuple[float, float]  # relative payload change (-0.3, 0.3) = +-30 %
    waypoint_jitter: float  # m, uniform per coordinate
    speed_scale: tuple[float, float]  # > 1 = faster (segment durations divided by it)
    controllers: tuple[str, ...]
    management: tuple[bool, ...]
    sensing: dict[str, dict[str, Any]]  # sensing mode -> SensingConfig field overrides (cdpr_sim.sensing)
    raw: dict = field(default_factory=dict, compare=False)


def spec_from_dict(data: Mapping[str, Any]) -> CampaignSpec:
    """Validate a parsed campaign mapping (see the module docstring)."""
    if not isinstance(data, Mapping):
        raise _fail("<root>", "the file must contain a mapping")
    known = {
        "name",
        "seed",
        "samples",
        "base_scenario",
        "duration",
        "obstacle",
        "push",
        "payload",
        "trajectory",
        "controllers",
        "management",
        "sensing",
    }
    unknown = set(data) - known
    if unknown:
        raise _fail(sorted(unknown)[0], f"unknown key; known: {', '.join(sorted(known))}")
    seed, samples = data.get("seed", 0), data.get("samples")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise _fail("seed", f"must be an integer >= 0, got {seed!r}")
    if not isinstance(samples, int) or isinstance(samples, bool) or samples < 1:
        raise _fail("samples", f"must be an integer >= 1 (number of samples), got {samples!r}")
    duration = data.get("duration")
    if duration is not None and (not isinstance(duration, (int, float)) or duration <= 0):
        raise _fail("duration", f"must be a positive number of seconds or null, got {duration!r}")
    ob = _section(data, "obstacle", set(ObstacleDistribution.__dataclass_fields__))
    cables = tuple(ob.pop("cables", ObstacleDistribution.cables))
    if not cables or not all(isinstance(c, int) and 1 <= c <= 8 for c in cables):
        raise _fail("obstacle.cables", f"must be a non-empty list of cable numbers 1..8, got {list(cables)!r}")
    obstacle = ObstacleDistribution(
        contact_probability=_prob(ob.get("contact_probability", 0.8), "obstacle.contact_probability"),
        cables=cables,
        radius=_range(ob.get("radius", [0.03, 0.08]), "obstacle.radius", 1e-3),
        length=_range(ob.get("length", [0.4, 0.8]), "obstacle.length", 1e-3),
        hit_time=_range(ob.get("hit_time", [1.0, 6.0]), "obstacle.hit_time", 0.0),
        along_cable=_range(ob.get("along_cable", [0.3, 0.75]), "obstacle.along_cable", 0.05, 0.95),
        withdraw_probability=_prob(ob.get("withdraw_probability", 0.5), "obstacle.withdraw_probability"),
        contact_duration=_range(ob.get("contact_duration", [0.5, 2.0]), "obstacle.contact_duration", 0.0),
        withdraw_speed=_range(ob.get("withdraw_speed", [0.2, 0.6]), "obstacle.withdraw_speed", 0.0),
        miss_margin=_range(ob.get("miss_margin", 0.05), "obstacle.miss_margin", 0.0)[0],
        attempts=int(ob.get("attempts", 40)),
    )
    pu = _section(data, "push", set(PushDistribution.__dataclass_fields__))
    push = PushDistribution(
        probability=_prob(pu.get("probability", 0.0), "push.probability"),
        force=_range(pu.get("force", [5.0, 30.0]), "push.force", 0.0),
        start_time=_range(pu.get("start_time", [1.0, 5.0]), "push.start_time", 0.0),
        duration=_range(pu.get("duration", [0.3, 1.0]), "push.duration", 1e-3),
    )
    tr = _section(data, "trajectory", {"waypoint_jitter", "speed_scale"})
    jitter = _range(tr.get("waypoint_jitter", 0.0), "trajectory.waypoint_jitter", 0.0, 1.0)[0]
    controllers = tuple(data.get("controllers") or ("res_iss_clf_qp",))
    bad = [c for c in controllers if c not in CONTROLLER_NAMES]
    if bad:
        raise _fail("controllers", f"unknown controller {bad[0]!r}; known: {', '.join(CONTROLLER_NAMES)}")
    management = tuple(data.get("management", (True,)))
    if not management or not all(isinstance(m, bool) for m in management):
        raise _fail("management", f"must be a list of true/false, got {list(management)!r}")
    sensing = _sensing(data.get("sensing") or {"ideal": {}})
    return CampaignSpec(
        name=str(data.get("name", "campaign")),
        seed=seed,
        samples=samples,
        base_scenario=str(data.get("base_scenario", "reference")),
        duration=None if duration is None else float(duration),
        obstacle=obstacle,
        push=push,
        payload=_range(data.get("payload", [0.0, 0.0]), "payload", -0.9, 10.0),
        waypoint_jitter=jitter,
        speed_scale=_range(tr.get("speed_scale", [1.0, 1.0]), "trajectory.speed_scale", 1e-3),
        controllers=controllers,
        management=management,
        sensing=sensing,
        raw=dict(data),
    )


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and validate a campaign YAML."""
    path = Path(path)
    if not path.is_file():
        raise CampaignSpecError(f"campaign spec {path}: no such file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise CampaignSpecError(f"campaign spec {path}: invalid YAML: {exc}") from exc
    return spec_from_dict(data)
