"""Solid geometry of the library's parts, built from the library's dimensions.

Each part is a short list of primitives (boxes, cylinders) in the part's own frame. The same
primitives are the collision geometry (exact, so they bound the part), the source of the visual
meshes (``scripts/make_meshes.py`` exports them with trimesh) and of the inertials (the mass of
the part sits at the centroid of its solid, with the solid's inertia scaled to that mass).

Part frames: the twist unit in its own frame (= its Ip1 port frame), the casing in the module's
joint frame before the joint turns, a link in the joint frame after it turns (it rides the flange).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from moirs_gym.errors import raise_if_interrupted
from moirs_gym.library import Library, load_library

if TYPE_CHECKING:
    import trimesh


@dataclass(frozen=True)
class Primitive:
    """A box (``size``) or a z-axis cylinder (``radius``, ``length``) placed by ``origin`` in a part frame."""

    kind: str
    origin: tuple[float, float, float]
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.0
    length: float = 0.0


@dataclass(frozen=True)
class Inertial:
    """A part's mass (kg), centre of mass and inertia (kg m^2): what its URDF link and the dynamics use."""

    mass: float
    com: tuple[float, float, float]
    inertia: tuple[tuple[float, float, float], ...]  # 3x3 about the COM, in the part frame


def _box_between(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> Primitive:
    lo_, hi_ = np.asarray(lo), np.asarray(hi)
    return Primitive("box", tuple((lo_ + hi_) / 2), size=tuple(hi_ - lo_))


def part_primitives(part: str, library: Library | None = None) -> tuple[Primitive, ...]:
    """The primitives of a part: ``twist_unit``, ``casing`` or a link name (``S1`` ... ``C2``)."""
    lib = library or load_library()
    if part == "twist_unit":
        tu = lib.twist_unit
        return (Primitive("box", tu.center, size=tu.size),)
    if part == "casing":
        c = lib.casing
        return (Primitive("cylinder", (0.0, 0.0, -c.length / 2), radius=c.diameter / 2, length=c.length),)
    link = lib.links[part]
    px, _, pz = link.port
    if link.kind == "straight":
        s = lib.link_sections["straight"]
        collar = Primitive("cylinder", (0.0, 0.0, pz), radius=s["collar_diameter"] / 2, length=s["height"])
        body = _box_between((0.0, -s["width"] / 2, pz - s["height"] / 2), (px, s["width"] / 2, pz + s["height"] / 2))
        return (collar, body)
    s = lib.link_sections["curved"]
    t, w = s["plate_thickness"], s["width"]
    # An L-bracket: a plate across the flange out to the port, then down along the joint axis.
    top = _box_between((-w / 2, -w / 2, 0.0), (px, w / 2, t))
    side = _box_between((px - t, -w / 2, pz - w / 2), (px, w / 2, 0.0))
    return (top, side)


def part_names(library: Library | None = None) -> tuple[str, ...]:
    """Every part the library's modules are made of: the twist unit, the casing and each link."""
    lib = library or load_library()
    return ("twist_unit", "casing", *lib.links)


def part_mass(part: str, variant: str | None = None, library: Library | None = None) -> float:
    """Mass of a part; the casing part holds the actuator too, so its mass depends on the variant."""
    lib = library or load_library()
    if part == "twist_unit":
        return lib.twist_unit.mass
    if part == "casing":
        v = lib.variants[variant or lib.rules.first_variant]
        return v.actuator_mass + v.casing_mass
    return lib.links[part].mass


def import_trimesh() -> ModuleType:
    """trimesh, imported on first use (it is slow to import).

    Its import guards catch BaseException, so a Ctrl-C that lands in its import is swallowed: stop here.
    """
    import trimesh

    raise_if_interrupted()
    return trimesh


def primitive_mesh(p: Primitive) -> trimesh.Trimesh:
    """A trimesh mesh of one primitive, placed in its part frame."""
    trimesh = import_trimesh()
    if p.kind == "box":
        mesh = trimesh.creation.box(extents=p.size)
    else:
        mesh = trimesh.creation.cylinder(radius=p.radius, height=p.length, sections=32)
    mesh.apply_translation(p.origin)
    return mesh


@functools.cache
def part_mesh(part: str) -> trimesh.Trimesh:
    """The part's solid as one watertight trimesh mesh (the union of its primitives)."""
    trimesh = import_trimesh()
    meshes = [primitive_mesh(p) for p in part_primitives(part)]
    return meshes[0] if len(meshes) == 1 else trimesh.boolean.union(meshes)


@functools.cache
def part_inertial(part: str, variant: str | None = None) -> Inertial:
    """Inertial of a part: mass from the library at the solid's centroid, the solid's inertia scaled."""
    lib = load_library()
    mass = part_mass(part, variant, lib)
    mesh = part_mesh(part)
    com = np.asarray(mesh.center_mass, dtype=float)
    if part == "twist_unit":
        # The library gives the twist unit's principal inertia (A); its axes are the part frame's.
        inertia = np.diag(lib.twist_unit.inertia_principal)
    else:
        inertia = np.asarray(mesh.moment_inertia, dtype=float) * (mass / mesh.mass)
    return Inertial(mass, tuple(com), tuple(tuple(r) for r in inertia))
