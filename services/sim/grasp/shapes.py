"""The grasp world's test objects (thesis §3.2.1, §3.4): primitives, meshes, superquadrics and
compound objects, and the superquadric surface meshes they are built from.

Lengths in m, masses in kg. Which shapes Bullet builds exactly, and why concave
superquadrics are decomposed: ``docs/simulator.md``, section "grasp/world.py and
grasp/shapes.py".
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "KINDS",
    "MESHES",
    "PART_KINDS",
    "ObjectSpec",
    "Part",
    "compound_com",
    "compound_spec",
    "read_obj_vertices",
    "superquadric_surface",
    "write_obj",
]

# name -> (file under pybullet_data, scale): the scales of pybullet_data's own URDFs.
MESHES: dict[str, tuple[str, float]] = {
    "duck": ("duck_vhacd.obj", 0.05),
    "teddy": ("teddy2_VHACD_CHs.obj", 0.1),
    "mug": ("objects/mug_col.obj", 1.0),
}
KINDS = ("cylinder", "cuboid", "sphere", "mesh", "superquadric", "compound")
PART_KINDS = ("cylinder", "cuboid", "sphere", "superquadric")
# A primitive's exponents within this of a Bullet shape's are built as that shape (§3.4.1:
# box (0.1, 0.1), cylinder (0.1, 1), sphere (1, 1)); the box and cylinder are then exact
# where the superquadric only approximates them.
_EPS_TOL = 0.05
_FLAT_EPS = 0.2


@dataclass(frozen=True)
class Part:
    """One primitive of a compound object, placed in the compound's frame.

    ``kind`` and ``size_m`` as in :class:`ObjectSpec` (cylinder (radius, height) along the
    part's z, cuboid edge lengths, sphere (radius,), superquadric semi-axes); ``exponents``
    (ε1, ε2) of the superquadric it stands for; ``position_m`` (3,), m, ``quat_wxyz`` (4,):
    the part frame in the compound frame; ``name``: the primitive (and its model's) name.
    """

    name: str
    kind: str
    size_m: tuple[float, ...]
    exponents: tuple[float, float]
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.kind not in PART_KINDS:
            raise ValueError(f"part {self.name!r}: expected kind in {PART_KINDS}, found "
                             f"{self.kind!r}")
        if self.kind == "superquadric" and max(self.exponents) > 2.0:
            # Concave: it would need V-HACD into several hulls, not one shape of the array.
            raise ValueError(f"part {self.name!r}: concave superquadric (ε > 2) not supported "
                             f"in a compound, found exponents {self.exponents}")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Part:
        return cls(name=d["name"], kind=d["kind"], size_m=tuple(d["size_m"]),
                   exponents=(float(d["exponents"][0]), float(d["exponents"][1])),
                   position_m=tuple(d["position_m"]),  # type: ignore[arg-type]
                   quat_wxyz=tuple(d["quat_wxyz"]))  # type: ignore[arg-type]

    @property
    def semi_axes_m(self) -> tuple[float, float, float]:
        s = self.size_m
        if self.kind == "cylinder":
            return (s[0], s[0], 0.5 * s[1])
        if self.kind == "cuboid":
            return (0.5 * s[0], 0.5 * s[1], 0.5 * s[2])
        if self.kind == "sphere":
            return (s[0], s[0], s[0])
        return (s[0], s[1], s[2])


@dataclass(frozen=True)
class ObjectSpec:
    """One test object. Lengths in m, mass in kg.

    ``size_m``: cylinder (radius, height) along z; cuboid (x, y, z) edge lengths; sphere
    (radius,); superquadric (a1, a2, a3) semi-axes with ``exponents`` (ε1, ε2) as in Eq. 3.24;
    mesh: unused, ``mesh`` names an entry of :data:`MESHES`; compound: unused, ``parts`` holds
    the placed primitives (make one with :func:`compound_spec`).
    """

    kind: str
    size_m: tuple[float, ...] = ()
    exponents: tuple[float, float] = (1.0, 1.0)
    mesh: str = ""
    mass_kg: float = 0.2
    friction: float = 1.0  # Bullet multiplies it with the pad's 1.2
    parts: tuple[Part, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"expected kind in {KINDS}, found {self.kind!r}")
        if self.kind == "mesh" and self.mesh not in MESHES:
            raise ValueError(f"expected mesh in {sorted(MESHES)}, found {self.mesh!r}")
        if (self.kind == "compound") != bool(self.parts):
            raise ValueError(f"expected parts exactly for kind 'compound', found kind "
                             f"{self.kind!r} with {len(self.parts)} part(s)")

    @property
    def name(self) -> str:
        if self.kind == "mesh":
            return self.mesh
        if self.kind == "compound":
            counts: dict[str, int] = {}
            for part in self.parts:
                counts[part.name] = counts.get(part.name, 0) + 1
            return "compound_" + "_".join(f"{n}{k}" if n > 1 else k for k, n in counts.items())
        dims = "x".join(f"{1000 * s:g}" for s in self.size_m)
        if self.kind == "superquadric":
            dims += "_e" + "_".join(f"{e:g}" for e in self.exponents)
        return f"{self.kind}_{dims}mm"

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        if not self.parts:
            del out["parts"]  # manifests of simple objects read as before
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ObjectSpec:
        return cls(kind=d["kind"], size_m=tuple(d["size_m"]), exponents=tuple(d["exponents"]),
                   mesh=d["mesh"], mass_kg=d["mass_kg"], friction=d["friction"],
                   parts=tuple(Part.from_dict(p) for p in d.get("parts", ())))


def _part_kind(a: np.ndarray, eps: np.ndarray) -> str:
    e1, e2 = float(eps[0]), float(eps[1])
    if e1 <= _FLAT_EPS and e2 <= _FLAT_EPS:
        return "cuboid"
    if e1 <= _FLAT_EPS and abs(e2 - 1.0) < _EPS_TOL and np.isclose(a[0], a[1], rtol=1e-6):
        return "cylinder"
    if abs(e1 - 1.0) < _EPS_TOL and abs(e2 - 1.0) < _EPS_TOL and np.allclose(a, a[0], rtol=1e-6):
        return "sphere"
    return "superquadric"


def compound_spec(doc: str | Path | Mapping[str, Any], *, names: Collection[str] | None = None,
                  mass_kg: float = 0.2, friction: float = 1.0) -> ObjectSpec:
    """The compound object of a JSON file (path), JSON text or parsed dict (format of
    :func:`learning.superquadric.parse_compound`) as an :class:`ObjectSpec`.

    Each primitive's ``name`` must be one of ``names`` (default: the primitives of
    :mod:`services.sim.grasp.catalogue`, whose models a compound planner uses); a bad field
    raises ``ValueError`` naming it, e.g. ``primitives[1].a[2]: expected a positive number``.
    """
    from learning.superquadric import parse_compound

    if isinstance(doc, Path):
        where = str(doc)
        text: str | Mapping[str, Any] = doc.read_text()
    else:
        where, text = "compound", doc
    try:
        prims = parse_compound(text)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    if names is None:
        from services.sim.grasp.catalogue import PRIMITIVES

        names = PRIMITIVES
    parts = []
    for i, prim in enumerate(prims):
        if prim.name not in names:
            raise ValueError(f"{where}: primitives[{i}].name: unknown primitive {prim.name!r}; "
                             f"expected one of {', '.join(sorted(names))}")
        a = prim.a
        kind = _part_kind(a, prim.eps)
        size = {"cuboid": tuple(2.0 * a), "cylinder": (a[0], 2.0 * a[2]), "sphere": (a[0],),
                "superquadric": tuple(a)}[kind]
        parts.append(Part(prim.name, kind, tuple(float(v) for v in size),
                          (float(prim.eps[0]), float(prim.eps[1])),
                          tuple(float(v) for v in prim.position),  # type: ignore[arg-type]
                          tuple(float(v) for v in prim.quaternion_wxyz)))  # type: ignore[arg-type]
    return ObjectSpec("compound", mass_kg=mass_kg, friction=friction, parts=tuple(parts))


def _spow(x: np.ndarray, e: float) -> np.ndarray:
    return np.sign(x) * np.abs(x) ** e


def superquadric_surface(
    a_m: tuple[float, float, float], eps: tuple[float, float], n_lat: int = 24, n_lon: int = 48
) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (v, 3) and triangles (t, 3) of a superquadric surface mesh.

    Signed-power parametrisation x = a1 c(η)^ε1 c(ω)^ε2, y = a2 c(η)^ε1 s(ω)^ε2,
    z = a3 s(η)^ε1, whose points satisfy Eq. 3.24 with r = 1. Poles are single vertices.
    """
    e1, e2 = eps
    eta = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)[1:-1]
    omega = np.linspace(-np.pi, np.pi, n_lon, endpoint=False)
    ce, se = np.cos(eta)[:, None], np.sin(eta)[:, None]
    cw, sw = np.cos(omega)[None, :], np.sin(omega)[None, :]
    x = a_m[0] * _spow(ce, e1) * _spow(cw, e2)
    y = a_m[1] * _spow(ce, e1) * _spow(sw, e2)
    z = a_m[2] * _spow(se, e1) * np.ones_like(cw)
    ring = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    verts = np.vstack([[0.0, 0.0, -a_m[2]], ring, [0.0, 0.0, a_m[2]]])
    rows, top = len(eta), len(verts) - 1
    j = np.arange(n_lon)
    jn = (j + 1) % n_lon
    tris = [np.stack([np.zeros(n_lon, int), 1 + jn, 1 + j], axis=1)]
    for i in range(rows - 1):
        a, b = 1 + i * n_lon + j, 1 + i * n_lon + jn
        c, d = a + n_lon, b + n_lon
        tris += [np.stack([a, b, d], axis=1), np.stack([a, d, c], axis=1)]
    last = 1 + (rows - 1) * n_lon
    tris.append(np.stack([np.full(n_lon, top), last + j, last + jn], axis=1))
    return verts, np.vstack(tris)


def read_obj_vertices(path: Path) -> np.ndarray:
    with open(path) as f:
        rows = [line.split()[1:4] for line in f if line.startswith("v ")]
    return np.array(rows, dtype=float)


def write_obj(path: Path, verts: np.ndarray, tris: np.ndarray) -> None:
    with open(path, "w") as f:
        f.writelines(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in verts)
        f.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in tris)


def compound_com(parts: tuple[Part, ...]) -> np.ndarray:
    """Centre of mass (3,), m, of uniform-density parts, each weighted by its bounding-box
    volume (the lift test needs only a plausible mass distribution)."""
    vol = np.array([np.prod(part.semi_axes_m) for part in parts])
    pos = np.array([part.position_m for part in parts])
    out: np.ndarray = (vol[:, None] * pos).sum(axis=0) / vol.sum()
    return out
