"""Bad input for model folders and compound objects (issue 16).

Model folders (the golden run's bottle, grasp and boxes models): ``manifest.json`` mutated as
JSON (keys removed, values of other types, text cut or not UTF-8) and ``arrays.npz`` cut,
bit-flipped, replaced, or rewritten with other arrays and signed again in the manifest as a
careless tool would. The store must load the model or refuse the folder in one line naming
it; never a traceback, never a pickle (an object array that would touch a file when
unpickled leaves no file).

Compound objects: the object files of ``services/sim/grasp/objects`` mutated, and random
JSON, through ``compound_planner`` (with grasp models for every primitive, so a valid object
is combined and planned), ``object_spec`` and ``combine``. ``bench/fuzz.py`` runs them longer.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import shutil
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from learning.errors import PbdlabError
from services.app.store import ModelStore, read_kind
from services.trainer.artifact import ARRAYS, MANIFEST, array_sha256
from tests.test_fuzz_recordings import HANG_S, ci, one_line, within

MODELS = Path(__file__).parent / "data" / "regress" / "models"
KINDS = ("bottle", "grasp", "boxes")
OBJECTS = Path(__file__).resolve().parents[1] / "services" / "sim" / "grasp" / "objects"


# --- JSON mutations -------------------------------------------------------------------------

def json_values() -> st.SearchStrategy[Any]:
    leaves = st.none() | st.booleans() | st.integers(-(2**70), 2**70) \
        | st.floats(allow_nan=False) | st.text(max_size=8) \
        | st.sampled_from((0, -1, 1e308, 10**400, "", "bottle", "grasp", "boxes", 1, 2))
    return st.recursive(leaves, lambda kids: st.lists(kids, max_size=4)
                        | st.dictionaries(st.text(max_size=6), kids, max_size=4), max_leaves=8)


@dataclass(frozen=True)
class Edit:
    """One change at the node ``node`` (an index into the document's nodes, wrapped)."""

    node: int
    op: str  # delete, replace, listed, text, null, add
    value: Any
    key: str


def edits() -> st.SearchStrategy[Edit]:
    return st.builds(Edit, st.integers(0, 10_000),
                     st.sampled_from(("delete", "replace", "replace", "listed", "text", "null",
                                      "add")),
                     json_values(), st.text(max_size=6))


def _nodes(doc: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [path]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _nodes(v, (*path, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _nodes(v, (*path, i))
    return out


def edit(doc: Any, changes: list[Edit]) -> Any:
    doc = copy.deepcopy(doc)
    for e in changes:
        paths = _nodes(doc)
        path = paths[e.node % len(paths)]
        if not path:
            doc = e.value if e.op == "replace" else doc
            continue
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        last = path[-1]
        old = parent[last]
        if e.op == "delete":
            del parent[last]
        elif e.op == "replace":
            parent[last] = e.value
        elif e.op == "listed":
            parent[last] = [old]
        elif e.op == "text":
            parent[last] = json.dumps(old)
        elif e.op == "null":
            parent[last] = None
        elif isinstance(old, dict):
            old[e.key] = e.value
        elif isinstance(old, list):
            old.append(e.value)
    return doc


@dataclass(frozen=True)
class TextDamage:
    """Damage to a file's bytes: cut at a fraction, one bit flipped, or bytes spliced in."""

    cut: float | None
    flip: int | None
    splice: bytes


def text_damage() -> st.SearchStrategy[TextDamage]:
    return st.builds(TextDamage, st.none() | st.floats(0, 1), st.none() | st.integers(0, 2**20),
                     st.sampled_from((b"", b"\xff\xfe", b"[" * 100_000, b"\x00", b"NaN", b"}"))
                     | st.binary(max_size=6))


def damage(data: bytes, d: TextDamage) -> bytes:
    b = bytearray(data)
    if d.flip is not None and b:
        b[(d.flip >> 3) % len(b)] ^= 1 << (d.flip & 7)
    if d.splice:
        at = (d.flip or 0) % (len(b) + 1)
        b[at:at] = d.splice
    if d.cut is not None:
        b = b[: int(len(b) * d.cut)]
    return bytes(b)


# --- model folders --------------------------------------------------------------------------


class _TouchOnLoad:
    """Unpickling this touches ``path``: the proof that something ran a pickle."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.touch, (self.path,))


@dataclass(frozen=True)
class ArrayChange:
    """A change to the arrays: ``op`` on the array ``index`` (wrapped), then signed again in
    the manifest when ``resign``."""

    op: str  # drop, reshape, dtype, nan, empty, object, extra, scalar, bytes
    index: int
    resign: bool


def array_changes() -> st.SearchStrategy[ArrayChange]:
    return st.builds(ArrayChange, st.sampled_from(("drop", "reshape", "dtype", "nan", "empty",
                                                   "object", "extra", "scalar", "huge")),
                     st.integers(0, 1000), st.booleans())


@dataclass(frozen=True)
class FolderDamage:
    kind: str
    manifest_edits: list[Edit]
    manifest_text: TextDamage | None
    arrays: list[ArrayChange]
    npz_bytes: TextDamage | None
    resign_file: bool


def folder_damage() -> st.SearchStrategy[FolderDamage]:
    return st.builds(FolderDamage, st.sampled_from(KINDS), st.lists(edits(), max_size=3),
                     st.none() | text_damage(), st.lists(array_changes(), max_size=2),
                     st.none() | text_damage(), st.booleans())


def _npz(arrays: dict[str, Any]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # allow_pickle: object arrays are written as pickles
    return buf.getvalue()


def _changed(arrays: dict[str, np.ndarray], c: ArrayChange, marker: Path) -> dict[str, Any]:
    names = sorted(arrays)
    name = names[c.index % len(names)]
    a = arrays[name]
    out: dict[str, Any] = dict(arrays)
    if c.op == "drop":
        del out[name]
    elif c.op == "reshape":
        out[name] = a.reshape(-1)[::-1].copy() if a.size != 1 else a.reshape(1, 1)
    elif c.op == "dtype":
        numeric = a.dtype.kind in "biuf"
        out[name] = a.astype(np.float32 if a.dtype != np.float32 else np.int64) if numeric \
            else np.zeros(a.shape, dtype=np.int64)
    elif c.op == "nan":
        out[name] = np.full(a.shape, np.nan)
    elif c.op == "empty":
        out[name] = np.zeros((0,) + a.shape[1:], dtype=a.dtype)
    elif c.op == "object":
        out[name] = np.array([_TouchOnLoad(marker)], dtype=object)
    elif c.op == "extra":
        out[f"{name}.x"] = np.arange(3.0)
    elif c.op == "scalar":
        out[name] = np.array(7.0)
    else:  # huge
        out[name] = np.full(a.shape, 1e300) if a.dtype.kind == "f" else a
    return out


def make_folder(d: FolderDamage, root: Path, marker: Path) -> Path:
    """The model ``d.kind`` copied into ``root/model`` with its damage."""
    folder = root / "model"
    if folder.exists():
        shutil.rmtree(folder)
    shutil.copytree(MODELS / d.kind, folder)
    manifest = edit(json.loads((folder / MANIFEST).read_text()), d.manifest_edits)
    npz = (folder / ARRAYS).read_bytes()
    if d.arrays:
        with np.load(folder / ARRAYS, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        for c in d.arrays:
            arrays = _changed(arrays, c, marker)
        npz = _npz(arrays)
        if isinstance(manifest, dict) and any(c.resign for c in d.arrays):
            manifest["arrays"] = {k: array_sha256(v) for k, v in arrays.items()
                                  if not (isinstance(v, np.ndarray) and v.dtype == object)}
    if d.npz_bytes is not None:
        npz = damage(npz, d.npz_bytes)
    if d.resign_file and isinstance(manifest, dict):
        files = manifest.get("files")
        if isinstance(files, dict):
            files[ARRAYS] = hashlib.sha256(npz).hexdigest()
    text = json.dumps(manifest, indent=1).encode()
    if d.manifest_text is not None:
        text = damage(text, d.manifest_text)
    (folder / MANIFEST).write_bytes(text)
    (folder / ARRAYS).write_bytes(npz)
    return folder


def check_folder(d: FolderDamage, root: Path) -> str:
    """The store loads the damaged folder or refuses it in one line naming it; no pickle
    runs."""
    marker = root / "unpickled"
    marker.unlink(missing_ok=True)
    folder = make_folder(d, root, marker)
    outcome = "loaded"
    store = ModelStore()  # the second load, with the kind, is the cache's
    with within(HANG_S, "load"):
        for kind in (None, d.kind):
            try:
                store.load(folder, kind)
            except PbdlabError as exc:
                line = one_line(exc)
                assert str(folder) in line or folder.name in line, line
                outcome = "refused"
        try:
            read_kind(folder)
        except PbdlabError as exc:
            one_line(exc)
    assert not marker.exists(), "a pickle in arrays.npz was loaded"
    return outcome


# --- compound objects -----------------------------------------------------------------------

OBJECT_DOCS = {p.stem: json.loads(p.read_text()) for p in sorted(OBJECTS.glob("*.json"))}


def _primitive() -> st.SearchStrategy[dict[str, Any]]:
    number = st.floats(1e-4, 0.2) | st.sampled_from((0.0, -0.01, 1e-300, 1e300, 10**400)) \
        | st.integers(-2, 2)
    vec = st.lists(number, min_size=0, max_size=5)
    return st.fixed_dictionaries(
        {"name": st.sampled_from(("box1", "box2", "sphere1", "cylinder1", "unknown", ""))},
        optional={"a": vec, "eps": vec, "position": vec, "quaternion_wxyz": vec,
                  "colour": st.text(max_size=3)})


def compound_docs() -> st.SearchStrategy[Any]:
    """A real object file edited, a random compound, or any JSON."""
    real = st.builds(edit, st.sampled_from(sorted(OBJECT_DOCS)).map(OBJECT_DOCS.__getitem__),
                     st.lists(edits(), max_size=3))
    built = st.fixed_dictionaries({"primitives": st.lists(_primitive(), max_size=3)},
                                  optional={"name": json_values(), "description": st.text()})
    return st.one_of(real, real, built, json_values())


@pytest.fixture(scope="module")
def primitive_models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_primitive_models(tmp_path_factory.mktemp("primitives"))


def make_primitive_models(root: Path) -> Path:
    """A grasp model (the golden run's sphere) under every primitive name the object files
    use: enough to combine and plan any valid compound object."""
    names = {p["name"] for doc in OBJECT_DOCS.values() for p in doc["primitives"]}
    for name in sorted(names):
        shutil.copytree(MODELS / "grasp", root / name)
    return root


def check_compound(doc: Any, text: TextDamage | None, root: Path, primitives: Path) -> str:
    """``compound_planner``, ``object_spec`` and ``combine`` on the object: a planner that
    plans, or one line naming the object file (or the primitive model folder it lacks)."""
    from services.app.grasp import combine, compound_planner, object_spec

    path = root / "object.json"
    data = json.dumps(doc).encode()
    if text is not None:
        data = damage(data, text)
    path.write_bytes(data)
    outcome = "planned"
    with within(HANG_S, "compound"):
        try:
            built = compound_planner(path, primitives)
            plan = built.planner.plan(np.array([0.0, -0.12, 0.05, 1, 0, 0, 0, 1, 0]))
            assert np.isfinite(plan.position).all()
        except PbdlabError as exc:
            line = one_line(exc)
            assert str(path) in line or str(primitives) in line, line  # the file or folder
            outcome = "refused"
        try:
            object_spec(compound=str(path))
        except PbdlabError as exc:
            one_line(exc)
        if text is None:
            try:
                combine(doc, {})
            except PbdlabError as exc:
                one_line(exc)
    return outcome


# --- the tests ------------------------------------------------------------------------------


def _at(kind: str, *path: str) -> int:
    """The node index :func:`edit` gives the field ``path`` of ``kind``'s manifest."""
    return _nodes(json.loads((MODELS / kind / MANIFEST).read_text())).index(path)


def _set(kind: str, value: Any, *path: str) -> FolderDamage:
    return FolderDamage(kind, [Edit(_at(kind, *path), "replace", value, "")], None, [], None,
                        False)


def test_damaged_model_folders_load_or_are_refused_in_one_line(tmp_path: Path) -> None:
    @given(folder_damage())
    # What fuzzing found: each was a traceback, not a line.
    @example(FolderDamage("bottle", [], TextDamage(None, None, b"[" * 100_000), [], None,
                          False))  # RecursionError in json
    @example(_set("bottle", {"a": 1}, "kind"))  # TypeError: unhashable kind
    @example(_set("grasp", None, "files"))  # AttributeError on None
    @example(_set("grasp", None, "arrays"))  # TypeError: set(None)
    @example(_set("boxes", None, "primitives"))  # TypeError in the loader
    @example(_set("boxes", ["big"], "labels"))  # ValueError: dict(list) outside its try
    @example(_set("boxes", [], "parameters"))  # AttributeError: list.get
    # arrays.npz cut, its sha256 written again: EOFError / BadZipFile out of numpy
    @example(FolderDamage("grasp", [], None, [], TextDamage(0.5, None, b""), True))
    # an array signed again in a shape the loader does not take: TypeError in learning/
    @example(FolderDamage("bottle", [], None, [ArrayChange("reshape", 276, True)], None, True))
    # a pickle signed again: refused, never unpickled
    @example(FolderDamage("boxes", [], None, [ArrayChange("object", 0, True)], None, True))
    @ci(40)
    def prop(d: FolderDamage) -> None:
        check_folder(d, tmp_path)

    prop()


def test_an_array_header_claiming_terabytes_is_refused_before_numpy_allocates(
        tmp_path: Path) -> None:
    folder = tmp_path / "model"
    shutil.copytree(MODELS / "grasp", folder)
    npz = folder / ARRAYS
    with zipfile.ZipFile(npz, "a") as zf:  # one more member: a header claiming 8 TB
        header = io.BytesIO()
        np.lib.format.write_array_header_1_0(
            header, {"descr": "<f8", "fortran_order": False, "shape": (10**12,)})
        zf.writestr("huge.npy", header.getvalue() + bytes(64))  # magic, header, 64 bytes
    manifest = json.loads((folder / MANIFEST).read_text())
    manifest["files"][ARRAYS] = hashlib.sha256(npz.read_bytes()).hexdigest()
    (folder / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(PbdlabError, match=r"huge\.npy.*claims shape \(1000000000000,\)"):
        ModelStore().load(folder)  # was MemoryError: numpy allocates before it reads


def test_compound_objects_plan_or_are_refused_in_one_line(tmp_path: Path,
                                                          primitive_models: Path) -> None:
    @given(compound_docs(), st.none() | text_damage())
    @example(OBJECT_DOCS["spray_flask"], None)  # the real file plans
    # What fuzzing found: an integer no float holds (OverflowError), JSON nested past the
    # recursion limit (RecursionError), a field name with a newline (a message of two lines).
    @example({"primitives": [{"name": "box1", "a": [10**400, 1, 1], "eps": [1, 1]}]}, None)
    @example({}, TextDamage(None, None, b"[" * 100_000))
    @example({"\nname": 1, "primitives": []}, None)
    @ci(20)
    def prop(doc: Any, text: TextDamage | None) -> None:
        check_compound(doc, text, tmp_path, primitive_models)

    prop()


def fuzz_targets(folder: Path) -> dict[str, tuple[st.SearchStrategy[Any], Callable[[Any], str]]]:
    """The properties above by name, as ``bench/fuzz.py`` runs them: (strategy, check)."""
    primitives = make_primitive_models(folder / "primitives")
    return {
        "artifact.folders": (folder_damage(), lambda d: check_folder(d, folder)),
        "compound.objects": (st.tuples(compound_docs(), st.none() | text_damage()),
                             lambda a: check_compound(*a, folder, primitives)),
    }

