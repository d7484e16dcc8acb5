"""Named objects for grasp planning: familiar objects, the thesis' shape primitives (Table
3.3) and the compound objects of Table 3.2 (``services/sim/objects/*.json``).

A compound object file lists placed primitives in the format of
:func:`learning.superquadric.parse_compound`; each primitive's ``name`` is also the name of
the primitive model folder a planner looks for (``--primitives DIR`` → ``DIR/<name>/``).
"""

from __future__ import annotations

from pathlib import Path
from types import MappingProxyType

from services.sim.grasp.shapes import ObjectSpec

__all__ = ["COMPOUNDS", "FAMILIAR", "PRIMITIVES", "compound_path", "object_spec"]

OBJECTS_DIR = Path(__file__).with_name("objects")

# Superquadric exponents (ε1, ε2) of Eq. 3.24 for the primitives' shapes (§3.4.1): a sphere
# is (1, 1), a box (0.1, 0.1), a cylinder (0.1, 1) (flat ends, round sides).
SPHERE_EPS = (1.0, 1.0)
BOX_EPS = (0.1, 0.1)
CYLINDER_EPS = (0.1, 1.0)

# Table 3.3 (sizes in cm there; m here, boxes as full edge lengths x, y, z).
PRIMITIVES: MappingProxyType[str, ObjectSpec] = MappingProxyType({
    "sphere1": ObjectSpec("sphere", (0.07,)),
    "cylinder1": ObjectSpec("cylinder", (0.04, 0.15)),
    "box1": ObjectSpec("cuboid", (0.06, 0.095, 0.08)),
    "box2": ObjectSpec("cuboid", (0.04, 0.11, 0.045)),
    "box3": ObjectSpec("cuboid", (0.025, 0.04, 0.07)),
    "box4": ObjectSpec("cuboid", (0.525, 0.03, 0.525)),
    "box5": ObjectSpec("cuboid", (0.028, 0.576, 0.027)),
})

# Familiar objects (§3.3): the shapes above and three meshes shipped with pybullet_data.
FAMILIAR: MappingProxyType[str, ObjectSpec] = MappingProxyType({
    "cylinder": PRIMITIVES["cylinder1"],
    "cuboid": PRIMITIVES["box1"],
    "sphere": ObjectSpec("sphere", (0.05,)),
    "duck": ObjectSpec("mesh", mesh="duck"),
    "teddy": ObjectSpec("mesh", mesh="teddy"),
    "mug": ObjectSpec("mesh", mesh="mug"),
})

COMPOUNDS = ("novel_object", "spray_flask", "bedside_table")


def object_spec(name: str) -> ObjectSpec:
    """A familiar object or a primitive by name; ``ValueError`` naming the valid ones."""
    if name in FAMILIAR:
        return FAMILIAR[name]
    if name in PRIMITIVES:
        return PRIMITIVES[name]
    valid = ", ".join([*FAMILIAR, *PRIMITIVES])
    raise ValueError(f"unknown object {name!r}; valid objects: {valid} (or a superquadric "
                     f"a1,a2,a3,e1,e2)")


def compound_path(name: str) -> Path:
    """The shipped JSON file of a compound object of Table 3.2."""
    if name not in COMPOUNDS:
        raise ValueError(f"unknown compound object {name!r}; shipped: {', '.join(COMPOUNDS)}")
    return OBJECTS_DIR / f"{name}.json"
