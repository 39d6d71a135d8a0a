"""The MOIRs Mark-2 modular library, loaded from ``assets/library.yaml`` into frozen dataclasses.

Every number of the library lives in that one YAML file; code reads it through :func:`load_library`.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import yaml

from moirs_gym.data import LIBRARY_FILE
from moirs_gym.errors import InputError

LINK_KINDS = ("straight", "curved")  # the link shapes moirs_gym.geometry builds (from link_sections)


class LibraryError(InputError):
    """A library file whose parts name each other wrongly (a unit's port, a link's kind, a rule's variant)."""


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
    return _checked(
        path,
        Library(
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
            units={
                int(k): Unit(number=int(k), port=v["port"], has_link=bool(v["link"])) for k, v in raw["units"].items()
            },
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
        ),
    )


def _checked(path: str | Path, lib: Library) -> Library:
    """``lib``, if every name in it is one of its parts: the code looks them up (a wrong port was a
    KeyError deep in a command) or branches on them (a link kind ``Straight`` was built curved)."""
    for number, unit in lib.units.items():
        if unit.port not in lib.ports:
            raise LibraryError(f"library {path}: units.{number}.port {unit.port!r} is none of ports {list(lib.ports)}")
    for name, link in lib.links.items():
        if link.kind not in LINK_KINDS or link.kind not in lib.link_sections:
            kinds = [k for k in LINK_KINDS if k in lib.link_sections]
            raise LibraryError(f"library {path}: links.{name}.kind {link.kind!r} is none of {kinds}")
    rules = lib.rules
    for field, value in (
        ("first_variant", rules.first_variant),
        ("last_variant_above_dof.variant", rules.last_variant),
    ):
        if value not in lib.variants:
            raise LibraryError(f"library {path}: rules.{field} {value!r} is none of variants {list(lib.variants)}")
    if sorted(rules.order) != sorted(lib.variants):
        raise LibraryError(
            f"library {path}: rules.order {list(rules.order)} must list each of {list(lib.variants)} once"
        )
    if 0 not in lib.twist_angles_deg:  # conventional_only tasks allow only 0, and the GA's repair falls back on it
        raise LibraryError(f"library {path}: twist_angles_deg {list(lib.twist_angles_deg)} must hold 0")
    return lib


def fingerprint(library: Library | None = None) -> dict[str, str]:
    """A short hash of each part of the library: a section (``twist_angles_deg``, ``rules``), one entry
    of a keyed section (``variants.L``, ``links.S3``) or the order of its entries (``links order``).
    The name is left out: it changes no design.

    Policy and surrogate files record the fingerprint of the library they were made with, and are
    refused with another, as their inputs and outputs index its parts (:func:`differences`).
    """
    lib = library or load_library()
    record = {}
    for field in dataclasses.fields(lib):
        if field.name == "name":
            continue
        value = getattr(lib, field.name)
        if isinstance(value, dict):  # the order of its entries too: the env's one-hots and action table follow it
            record[f"{field.name} order"] = _digest(list(value))
        for key, part in value.items() if isinstance(value, dict) else [(None, value)]:
            plain = dataclasses.asdict(part) if dataclasses.is_dataclass(part) else part
            record[field.name if key is None else f"{field.name}.{key}"] = _digest(plain)
    return record


def _digest(value: object) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:12]


# The fingerprint of the library the files made before fingerprints were recorded (the shipped
# policies and surrogate of moirs-gym 0.1.0) were made with: the shipped assets/library.yaml.
SHIPPED_FINGERPRINT = {
    "variants order": "a7d1ebca845f",
    "variants.H": "e290e0e5d58f",
    "variants.L": "a69dbaf97e28",
    "twist_unit": "5d0ce5b7d9bb",
    "casing": "deb112e6839a",
    "ports order": "8b14295d54fe",
    "ports.Ip1": "f8bd58859f96",
    "ports.Ip2": "d6bf33c5276a",
    "units order": "d1be96124d99",
    "units.1": "0196370e0f8a",
    "units.2": "31ed562fdb8c",
    "units.3": "718d7a7f3f22",
    "units.4": "4831406abede",
    "twist_angles_deg": "bcbf92d4847e",
    "links order": "255fadbd6f88",
    "links.S1": "aa39c2b8e1cc",
    "links.S2": "6b845c5ca6d4",
    "links.C1": "dface2e80fb2",
    "links.C2": "2b5a2d36f363",
    "link_sections order": "7d62d2229c5b",
    "link_sections.straight": "da2acb5c49bc",
    "link_sections.curved": "b9c7a88bf7e4",
    "joint_limit": "f0a1b7875844",
    "tool_mass": "1187132475a4",
    "rules": "23f783d4986a",
}


def recorded_fingerprint(record: Mapping[str, object]) -> dict[str, str] | None:
    """The fingerprint a policy, surrogate or reference file's ``record`` holds under ``library``: the shipped
    library's when it has none (files made before fingerprints were recorded), None when it is not one."""
    made = record.get("library", SHIPPED_FINGERPRINT)
    if isinstance(made, dict) and all(isinstance(v, str) for v in made.values()):
        return made
    return None


def differences(made: Mapping[str, str], here: Mapping[str, str]) -> str:
    """The parts in which two fingerprints differ, e.g. ``links.S3 added, twist_angles_deg changed``
    (added: only in ``here``); empty when they agree."""
    parts = dict.fromkeys([*made, *here])
    return ", ".join(
        f"{k} {'added' if k not in made else 'removed' if k not in here else 'changed'}"
        for k in parts
        if made.get(k) != here.get(k)
    )
