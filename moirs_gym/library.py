"""The MOIRs Mark-2 modular library, loaded from ``assets/library.yaml`` into frozen dataclasses.

Every number of the library lives in that one YAML file; code reads it through :func:`load_library`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import yaml

from moirs_gym.data import LIBRARY_FILE


@dataclass(frozen=True)
class Variant:
    """A joint-module variant (H or L): its actuator and casing."""

    name: str
    actuator: str
    actuator_mass: float
    speed_rpm: float
    torque_nominal: float
    torque_peak: float
    max_count: int
    casing_mass: float

    @property
    def velocity_limit(self) -> float:
        """Joint speed limit in rad/s, from the actuator's rpm."""
        return self.speed_rpm * 2.0 * math.pi / 60.0


@dataclass(frozen=True)
class TwistUnit:
    """The twist unit on a module's input side: its inertial and box envelope (in its own frame, m and kg)."""

    mass: float
    inertia_principal: tuple[float, float, float]
    size: tuple[float, float, float]
    center: tuple[float, float, float]


@dataclass(frozen=True)
class Casing:
    """The actuator casing, a cylinder on the joint axis ending at the flange (dimensions in m)."""

    diameter: float
    length: float
    boss_diameter: float


@dataclass(frozen=True)
class Port:
    """An input port of the twist unit: where the pivot and the joint frame sit relative to it."""

    name: str
    pivot_offset: tuple[float, float, float]
    pivot_rotation_deg: float
    joint_offset: float


@dataclass(frozen=True)
class Unit:
    """A modular unit (1-4): which input port it uses and whether it carries a link."""

    number: int
    port: str
    has_link: bool


@dataclass(frozen=True)
class Link:
    """A link between modules: its shape and where its output port sits in the joint frame."""

    name: str
    kind: str  # "straight" or "curved"
    port: tuple[float, float, float]
    mass: float
    source: str


@dataclass(frozen=True)
class Rules:
    """The assembly rules a valid design obeys: variant order, first and last variants, DoF range."""

    first_variant: str
    last_variant_above_dof: int
    last_variant: str
    order: tuple[str, ...]
    dof_min: int
    dof_max: int


@dataclass(frozen=True)
class Library:
    """The whole library; ``variants``, ``ports``, ``units`` and ``links`` are keyed by name."""

    name: str
    variants: dict[str, Variant]
    twist_unit: TwistUnit
    casing: Casing
    ports: dict[str, Port]
    units: dict[int, Unit]
    twist_angles_deg: tuple[int, ...]
    links: dict[str, Link]
    link_sections: dict[str, dict[str, float]]
    joint_limit: float  # radians, symmetric
    tool_mass: float
    rules: Rules


def _tuple(values: list) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


@functools.lru_cache(maxsize=4)
def load_library(path: str | Path = LIBRARY_FILE) -> Library:
    """Load the library data file (cached: the library is immutable)."""
    raw = yaml.safe_load(Path(path).read_text())
    rules = raw["rules"]
    return Library(
        name=raw["name"],
        variants={k: Variant(name=k, **v) for k, v in raw["variants"].items()},
        twist_unit=TwistUnit(
            mass=float(raw["twist_unit"]["mass"]),
            inertia_principal=_tuple(raw["twist_unit"]["inertia_principal"]),
            size=_tuple(raw["twist_unit"]["size"]),
            center=_tuple(raw["twist_unit"]["center"]),
        ),
        casing=Casing(**{k: float(v) for k, v in raw["casing"].items()}),
        ports={
            k: Port(
                name=k,
                pivot_offset=_tuple(v["pivot_offset"]),
                pivot_rotation_deg=float(v["pivot_rotation_deg"]),
                joint_offset=float(v["joint_offset"]),
            )
            for k, v in raw["ports"].items()
        },
        units={int(k): Unit(number=int(k), port=v["port"], has_link=bool(v["link"])) for k, v in raw["units"].items()},
        twist_angles_deg=tuple(int(a) for a in raw["twist_angles_deg"]),
        links={
            k: Link(name=k, kind=v["kind"], port=_tuple(v["port"]), mass=float(v["mass"]), source=v["source"])
            for k, v in raw["links"].items()
        },
        link_sections={k: {kk: float(vv) for kk, vv in v.items()} for k, v in raw["link_sections"].items()},
        joint_limit=math.radians(float(raw["joint"]["limit_deg"])),
        tool_mass=float(raw["frames"]["tool_mass"]),
        rules=Rules(
            first_variant=rules["first_variant"],
            last_variant_above_dof=int(rules["last_variant_above_dof"]["dof"]),
            last_variant=rules["last_variant_above_dof"]["variant"],
            order=tuple(rules["order"]),
            dof_min=int(rules["dof_min"]),
            dof_max=int(rules["dof_max"]),
        ),
    )
