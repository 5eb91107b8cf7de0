"""Radiosity scenes: meshes in scene units with a reflectance and an emission each.

A scene file is TOML with one ``[[object]]`` table per object::

    [[object]]
    name = "room"                     # optional; default: the mesh file's stem
    mesh = "room.ply"                 # a mesh file (relative to the scene file), a model name
                                      # on the model search path, or procedural:NAME
    reflectance = [0.7, 0.7, 0.7]     # RGB in [0, 1), or one number for grey
    emission = [0.0, 0.0, 0.0]        # emitted exitance, W/m², RGB or one number, >= 0
    scale = 1.0                       # optional, > 0 (one number or three): x' = R(s·x) + t
    rotate_deg = [0.0, 0.0, 0.0]      # optional, about x, then y, then z (R = Rz Ry Rx)
    translate = [0.0, 0.0, 0.0]       # optional
    flip = false                      # optional: reverse the winding (swap front and back)
    [object.params]                   # optional, procedural models only: generator arguments

``procedural:room`` and ``procedural:ceiling_light`` are
:func:`harness.radiosity.rooms.room` and :func:`~harness.radiosity.rooms.ceiling_light`;
every other ``procedural:NAME`` is a :mod:`harness.procedural` model built with
``normalise=False`` (its stated dimensions). Mesh files keep their own units. Faces
reflect and emit on their front side only (counter-clockwise seen from the front); light
reaching a face's back is absorbed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from harness.errors import HarnessError
from harness.mesh import Mesh, from_arrays, load_mesh
from harness.radiosity.rooms import ceiling_light, room

log = logging.getLogger(__name__)

OBJECT_KEYS = (
    "name",
    "mesh",
    "reflectance",
    "emission",
    "scale",
    "rotate_deg",
    "translate",
    "flip",
    "params",
)
TOP_KEYS = ("object", "description")


@dataclass(frozen=True, eq=False)
class SceneObject:
    """One object of a scene.

    Attributes
    ----------
    name : str
        Unique within the scene; names the object in outputs.
    mesh : Mesh
        In scene units (not normalised), after the object's transform.
    reflectance : (3,) float64
        RGB diffuse reflectance in [0, 1).
    emission : (3,) float64
        RGB emitted exitance, W/m², >= 0.
    """

    name: str
    mesh: Mesh
    reflectance: np.ndarray
    emission: np.ndarray


@dataclass(frozen=True, eq=False)
class Scene:
    """Objects and their faces as combined per-face arrays (objects concatenated in order).

    Build with :func:`make_scene` or :func:`load_scene`, which validate.
    """

    objects: tuple[SceneObject, ...]
    source: str = "<memory>"

    @property
    def n_faces(self) -> int:
        return int(self.object_ranges[-1, 1])

    @property
    def names(self) -> list[str]:
        return [o.name for o in self.objects]

    @cached_property
    def object_ranges(self) -> np.ndarray:
        """(n_obj, 2) int64 ``[start, end)`` face range of each object in the combined arrays."""
        counts = np.array([o.mesh.n_faces for o in self.objects], dtype=np.int64)
        end = np.cumsum(counts)
        return np.stack([end - counts, end], axis=1)

    @cached_property
    def vertices(self) -> np.ndarray:
        """(V, 3) float64 scene-unit vertices of all objects."""
        return np.ascontiguousarray(np.concatenate([o.mesh.vertices for o in self.objects]))

    @cached_property
    def faces(self) -> np.ndarray:
        """(F, 3) int64 faces indexing :attr:`vertices`."""
        offsets = np.cumsum([0] + [len(o.mesh.vertices) for o in self.objects[:-1]])
        return np.ascontiguousarray(
            np.concatenate([o.mesh.faces + k for o, k in zip(self.objects, offsets, strict=True)])
        )

    @cached_property
    def face_object(self) -> np.ndarray:
        """(F,) int64 object index of each face."""
        r = self.object_ranges
        return np.repeat(np.arange(len(r), dtype=np.int64), r[:, 1] - r[:, 0])

    @cached_property
    def local_face(self) -> np.ndarray:
        """(F,) int64 index of each face in its object's own mesh (input order)."""
        return np.arange(self.n_faces, dtype=np.int64) - self.object_ranges[self.face_object, 0]

    @cached_property
    def scene_mesh(self) -> Mesh:
        """All faces as one :class:`Mesh` in scene units (not normalised)."""
        return from_arrays(self.vertices, self.faces, name="scene", normalise=False)

    @property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) float64 corner coordinates, scene units."""
        return self.scene_mesh.triangles

    @property
    def area_normals(self) -> np.ndarray:
        """(F, 3) float64 area-weighted normals, scene units."""
        return self.scene_mesh.area_normals

    @property
    def areas(self) -> np.ndarray:
        """(F,) float64 face areas, scene units²."""
        return self.scene_mesh.areas

    @property
    def normals(self) -> np.ndarray:
        """(F, 3) float64 unit normals; zero for degenerate faces."""
        return self.scene_mesh.normals

    @property
    def centroids(self) -> np.ndarray:
        """(F, 3) float64 face centres, scene units."""
        return self.scene_mesh.centroids

    @cached_property
    def reflectance(self) -> np.ndarray:
        """(F, 3) float64 per-face RGB reflectance."""
        return np.stack([o.reflectance for o in self.objects])[self.face_object]

    @cached_property
    def emission(self) -> np.ndarray:
        """(F, 3) float64 per-face RGB emitted exitance, W/m²."""
        return np.stack([o.emission for o in self.objects])[self.face_object]

    @cached_property
    def mesh(self) -> Mesh:
        """All faces as one normalised :class:`Mesh` (radius 0.5) for ray work.

        Radiosity is scale-invariant, so rays may be traced here; ``mesh.scale``
        and ``mesh.offset`` map back to scene units.
        """
        return from_arrays(self.vertices, self.faces, name=Path(self.source).stem or "scene")


def _rgb(value: Any, where: str, key: str) -> np.ndarray:
    """One number or three numbers -> (3,) float64."""
    if isinstance(value, bool):
        raise HarnessError(f"{where}: key {key!r}: expected a number or 3 numbers, got {value!r}")
    if isinstance(value, int | float):
        return np.full(3, float(value))
    if (
        isinstance(value, list | tuple | np.ndarray)
        and len(value) == 3
        and all(isinstance(x, int | float | np.floating | np.integer) for x in value)
        and not any(isinstance(x, bool) for x in value)
    ):
        return np.asarray(value, dtype=np.float64)
    raise HarnessError(f"{where}: key {key!r}: expected a number or 3 numbers, got {value!r}")


def _vec3(value: Any, where: str, key: str) -> np.ndarray:
    if (
        isinstance(value, list | tuple)
        and len(value) == 3
        and all(isinstance(x, int | float) and not isinstance(x, bool) for x in value)
    ):
        out = np.asarray(value, dtype=np.float64)
        if np.isfinite(out).all():
            return out
        raise HarnessError(f"{where}: key {key!r}: values must be finite, got {value!r}")
    raise HarnessError(f"{where}: key {key!r}: expected 3 numbers, got {value!r}")


def rotation_matrix(rotate_deg: np.ndarray) -> np.ndarray:
    """(3, 3) rotation about x, then y, then z by the given degrees: ``Rz @ Ry @ Rx``."""
    ax, ay, az = np.radians(np.asarray(rotate_deg, dtype=np.float64))
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def transform_mesh(
    mesh: Mesh,
    scale: float | np.ndarray = 1.0,
    rotate_deg: np.ndarray | None = None,
    translate: np.ndarray | None = None,
    name: str | None = None,
    flip: bool = False,
) -> Mesh:
    """``x' = R(scale · x) + translate`` on a mesh's model-unit vertices; returns scene units.

    ``scale`` is one number or three (per axis), all > 0, so winding is kept;
    ``flip`` reverses every face's winding (the front becomes the back), keeping face order.
    """
    v = mesh.to_model_units(mesh.vertices) * np.asarray(scale, dtype=np.float64)
    if rotate_deg is not None:
        v = v @ rotation_matrix(rotate_deg).T
    if translate is not None:
        v = v + np.asarray(translate, dtype=np.float64)
    faces = mesh.faces[:, ::-1] if flip else mesh.faces
    return from_arrays(
        v, faces, name=name or mesh.name, source_face=mesh.source_face, normalise=False
    )


SCENE_GENERATORS = {"room": room, "ceiling_light": ceiling_light}


def _procedural(name: str, params: dict[str, Any], where: str) -> Mesh:
    from harness.procedural import GENERATORS

    if name in SCENE_GENERATORS:
        fn = SCENE_GENERATORS[name]
        kwargs = dict(params)
    elif name in GENERATORS:
        fn = GENERATORS[name]
        kwargs = {"normalise": False, **params}
    else:
        valid = ", ".join(sorted([*SCENE_GENERATORS, *GENERATORS]))
        raise HarnessError(f"{where}: key 'mesh': unknown procedural:{name} (choose from {valid})")
    try:
        return fn(**kwargs)
    except HarnessError as exc:
        raise HarnessError(f"{where}: key 'params': {exc}") from None
    except (TypeError, ValueError, IndexError, OverflowError) as exc:
        raise HarnessError(f"{where}: key 'params': bad parameters for {name} ({exc})") from None


def _resolve_mesh(spec: Any, params: dict[str, Any], base: Path, where: str) -> Mesh:
    from harness.models import find_model, search_path

    if not isinstance(spec, str) or not spec:
        raise HarnessError(f"{where}: key 'mesh': expected a file, model name or procedural:NAME")
    if spec.startswith("procedural:"):
        return _procedural(spec.split(":", 1)[1], params, where)
    if params:
        raise HarnessError(f"{where}: key 'params': only procedural meshes take parameters")
    local = base / spec
    if local.is_dir():
        raise HarnessError(f"{where}: key 'mesh': {local} is a folder, not a mesh file")
    path = local if local.is_file() else find_model(spec)
    if path is None:
        searched = ", ".join([str(base), *(str(p) for p in search_path())])
        raise HarnessError(
            f"{where}: key 'mesh': {spec!r} not found (searched {searched}; set HARNESS_MODEL_PATH)"
        )
    try:
        return load_mesh(path, normalise=False)
    except HarnessError as exc:
        raise HarnessError(f"{where}: key 'mesh': {exc}") from None


def _check_keys(raw: Any, where: str) -> None:
    """An ``[[object]]`` table with known keys and the required ones."""
    if not isinstance(raw, dict):
        raise HarnessError(f"{where}: expected a table")
    unknown = sorted(set(raw) - set(OBJECT_KEYS))
    if unknown:
        raise HarnessError(
            f"{where}: unknown key(s) {', '.join(map(repr, unknown))} "
            f"(valid keys: {', '.join(OBJECT_KEYS)})"
        )
    for key in ("mesh", "reflectance", "emission"):
        if key not in raw:
            raise HarnessError(f"{where}: missing key {key!r}")


def _material(raw: dict[str, Any], where: str) -> tuple[np.ndarray, np.ndarray]:
    """Reflectance in [0, 1) and finite emission >= 0, (3,) float64 each."""
    rho = _rgb(raw["reflectance"], where, "reflectance")
    if not ((rho >= 0) & (rho < 1)).all():
        raise HarnessError(
            f"{where}: key 'reflectance': values must be in [0, 1), got {rho.tolist()}"
        )
    emit = _rgb(raw["emission"], where, "emission")
    if not (np.isfinite(emit).all() and (emit >= 0).all()):
        raise HarnessError(
            f"{where}: key 'emission': values must be finite and >= 0, got {emit.tolist()}"
        )
    return rho, emit


def _placement(raw: dict[str, Any], where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Scale (3,) > 0, rotation (3,) in degrees, translation (3,) and the flip flag."""
    scale = raw.get("scale", 1.0)
    scale = (
        np.full(3, float(scale))
        if isinstance(scale, int | float) and not isinstance(scale, bool)
        else _vec3(scale, where, "scale")
    )
    if not ((scale > 0) & np.isfinite(scale)).all():
        raise HarnessError(f"{where}: key 'scale': must be > 0 and finite, got {scale.tolist()}")
    rot = _vec3(raw.get("rotate_deg", [0.0, 0.0, 0.0]), where, "rotate_deg")
    shift = _vec3(raw.get("translate", [0.0, 0.0, 0.0]), where, "translate")
    flip = raw.get("flip", False)
    if not isinstance(flip, bool):
        raise HarnessError(f"{where}: key 'flip': expected true or false, got {flip!r}")
    return scale, rot, shift, flip


def make_object(raw: dict[str, Any], base: Path = Path("."), where: str = "object") -> SceneObject:
    """Validate one ``[[object]]`` table into a :class:`SceneObject` (mesh loaded and transformed).

    ``base`` is the folder that relative mesh paths start from; ``where`` prefixes messages.
    """
    _check_keys(raw, where)
    params = raw.get("params", {})
    if not isinstance(params, dict):
        raise HarnessError(f"{where}: key 'params': expected a table")
    rho, emit = _material(raw, where)
    scale, rot, shift, flip = _placement(raw, where)
    name = raw.get("name")
    if name is not None and (not isinstance(name, str) or not name):
        raise HarnessError(f"{where}: key 'name': expected a non-empty string, got {name!r}")
    mesh = _resolve_mesh(raw["mesh"], params, base, where)
    name = name or mesh.name
    try:
        mesh = transform_mesh(mesh, scale, rot, shift, name=name, flip=flip)
    except HarnessError as exc:  # e.g. every face zero-area or overflowing at this scale
        raise HarnessError(f"{where}: {exc}") from None
    return SceneObject(name=name, mesh=mesh, reflectance=rho, emission=emit)


def make_scene(objects: list[SceneObject], source: str = "<memory>") -> Scene:
    """Validate objects into a :class:`Scene`.

    Raises
    ------
    HarnessError
        No objects, duplicate names, reflectance outside [0, 1), negative emission,
        or no object that emits from a face of positive area.
    """
    if not objects:
        raise HarnessError(f"{source}: the scene has no objects (add [[object]] tables)")
    names = [o.name for o in objects]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise HarnessError(f"{source}: key 'name': duplicate object names {dup} (give each a name)")
    for o in objects:
        rho = np.asarray(o.reflectance, dtype=np.float64)
        emit = np.asarray(o.emission, dtype=np.float64)
        if rho.shape != (3,) or not ((rho >= 0) & (rho < 1)).all():
            raise HarnessError(
                f"{source}: object {o.name!r}: key 'reflectance': need 3 values in [0, 1)"
            )
        if emit.shape != (3,) or not (np.isfinite(emit).all() and (emit >= 0).all()):
            raise HarnessError(f"{source}: object {o.name!r}: key 'emission': need 3 values >= 0")
    scene = Scene(objects=tuple(objects), source=source)
    if not ((scene.emission.sum(axis=1) > 0) & (scene.areas > 0)).any():
        raise HarnessError(
            f"{source}: key 'emission': no emitter (give at least one object emission > 0)"
        )
    return scene


def load_scene(path: str | Path) -> Scene:
    """Read a scene file (see module docstring); mesh paths are relative to the file."""
    from harness.config import read_toml

    p = Path(path)
    raw = read_toml(p, "scene")
    unknown = sorted(set(raw) - set(TOP_KEYS))
    if unknown:
        raise HarnessError(
            f"{p}: unknown key(s) {', '.join(map(repr, unknown))} "
            f"(valid keys: {', '.join(TOP_KEYS)})"
        )
    tables = raw.get("object", [])
    if not isinstance(tables, list):
        raise HarnessError(f"{p}: key 'object': use [[object]] tables")
    objects = [
        make_object(
            t,
            p.parent,
            where=f"{p}: object[{i}]"
            + (f" ({t['name']})" if isinstance(t, dict) and "name" in t else ""),
        )
        for i, t in enumerate(tables)
    ]
    scene = make_scene(objects, source=str(p))
    log.info("%s: %d objects, %d faces", p, len(objects), scene.n_faces)
    return scene
