"""Radiosity outputs: per-face CSV, a coloured PLY per object, a ray-cast PNG. All atomic.

``faces.csv`` has one row per input face, objects in scene order and faces in each
object's own input order: ``object`` (the object's name), ``face`` (its index in the
object's mesh), ``area`` (scene units²), ``B_r, B_g, B_b`` and, for a reference,
``noise_r, noise_g, noise_b``.

Tone mapping (PLY colours and the PNG): one exposure for the whole scene, ``L`` =
the area-weighted 99th percentile of face luminance (Rec. 709) over the faces that
do not emit (all faces if every face emits); then ``c = clip((B / L)^(1/2.2), 0, 1)``
per channel, as 8-bit. Emitters, and the brightest 1% of the other area, saturate.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from harness.errors import HarnessError
from harness.io import atomic_path, atomic_write_csv
from harness.radiosity.compare import LUMA
from harness.radiosity.scene import Scene

GAMMA = 2.2
PERCENTILE = 0.99
BACK_COLOUR = (40, 40, 40)
"""PNG colour of a face seen from its back side (faces are one-sided); misses are black."""
FACE_COLUMNS = ("object", "face", "area", "B_r", "B_g", "B_b")
NOISE_COLUMNS = ("noise_r", "noise_g", "noise_b")


def faces_frame(scene: Scene, B: np.ndarray, noise: np.ndarray | None = None) -> pd.DataFrame:
    """The ``faces.csv`` table (module docstring) for radiosity ``B`` (F, 3) in scene order."""
    B = np.asarray(B, dtype=np.float64)
    if B.shape != (scene.n_faces, 3):
        raise ValueError(f"B must be ({scene.n_faces}, 3), got {B.shape}")
    cols = {
        "object": np.array(scene.names, dtype=object)[scene.face_object],
        "face": scene.local_face,
        "area": scene.areas,
        "B_r": B[:, 0],
        "B_g": B[:, 1],
        "B_b": B[:, 2],
    }
    if noise is not None:
        for k, name in enumerate(NOISE_COLUMNS):
            cols[name] = np.asarray(noise, dtype=np.float64)[:, k]
    return pd.DataFrame(cols)


def write_faces_csv(
    path: str | Path, scene: Scene, B: np.ndarray, noise: np.ndarray | None = None
) -> Path:
    """Write ``faces.csv`` atomically; returns its path."""
    atomic_write_csv(path, faces_frame(scene, B, noise))
    return Path(path)


def read_faces_csv(path: str | Path) -> pd.DataFrame:
    """Read a ``faces.csv`` (a file or the folder holding it), checking its columns.

    Raises
    ------
    HarnessError
        Missing, unreadable or empty file, missing columns, non-numeric or
        non-finite values, negative areas.
    """
    p = faces_csv_path(path)
    if not p.is_file():
        raise HarnessError(f"{p}: no such file (expected a faces.csv from solve or reference)")
    try:
        frame = pd.read_csv(p)
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        why = "empty file" if isinstance(exc, pd.errors.EmptyDataError) else "not a CSV file"
        raise HarnessError(f"{p}: {why} (expected a faces.csv from solve or reference)") from None
    missing = [c for c in FACE_COLUMNS if c not in frame.columns]
    if missing:
        raise HarnessError(f"{p}: missing columns {missing} (expected {', '.join(FACE_COLUMNS)})")
    if frame.empty:
        raise HarnessError(f"{p}: no faces (header only)")
    numeric = ["face", "area", "B_r", "B_g", "B_b", *(c for c in NOISE_COLUMNS if c in frame)]
    for col in numeric:
        values = pd.to_numeric(frame[col], errors="coerce").to_numpy(dtype=np.float64)
        bad = ~np.isfinite(values)
        if col == "area":
            bad |= values < 0
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise HarnessError(
                f"{p}: column {col!r} row {k + 2}: {frame[col].iloc[k]!r} is not a finite "
                f"{'number >= 0' if col == 'area' else 'number'} ({int(bad.sum())} such rows)"
            )
        frame[col] = values.astype(np.int64) if col == "face" else values
    return frame


def faces_csv_path(path: str | Path) -> Path:
    """The ``faces.csv`` a path names: the file itself, or ``faces.csv`` in a folder."""
    p = Path(path)
    return p / "faces.csv" if p.is_dir() else p


def tone_map(scene: Scene, B: np.ndarray, exposure: float | None = None) -> np.ndarray:
    """8-bit display colours of per-face radiosity (module docstring).

    Parameters
    ----------
    scene : Scene
    B : (F, 3) float
    exposure : float, optional
        The luminance ``L`` that maps to white; default: the area-weighted 99th percentile.

    Returns
    -------
    (F, 3) uint8
    """
    B = np.asarray(B, dtype=np.float64)
    if exposure is None:
        exposure = exposure_level(scene, B)
    x = np.clip(np.maximum(B, 0.0) / exposure, 0.0, 1.0) ** (1.0 / GAMMA)
    return np.round(255.0 * x).astype(np.uint8)


def exposure_level(scene: Scene, B: np.ndarray) -> float:
    """Area-weighted 99th percentile of face luminance over non-emitting faces (> 0)."""
    y = np.asarray(B, dtype=np.float64) @ LUMA
    pick = (scene.emission.sum(axis=1) <= 0) & (scene.areas > 0)
    if not pick.any():
        pick = scene.areas > 0
    y, a = y[pick], scene.areas[pick]
    order = np.argsort(y)
    cum = np.cumsum(a[order]) / a.sum()
    level = float(y[order][min(np.searchsorted(cum, PERCENTILE), len(y) - 1)])
    return level if level > 0 else max(float(y.max()), 1.0)


def _safe_name(name: str) -> str:
    """A file name from an object name: never a path ('/' and '..' cannot survive)."""
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", name)
    return "_" + safe if safe.startswith(".") else safe


def write_ply(path: str | Path, vertices: np.ndarray, faces: np.ndarray, colours: np.ndarray):
    """Binary little-endian PLY with float32 vertices and per-face uchar RGB, atomically.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    colours : (F, 3) uint8
    """
    vert = np.ascontiguousarray(vertices, dtype="<f4")
    rec = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", 3), ("rgb", "u1", 3)])
    rec["n"] = 3
    rec["v"] = faces
    rec["rgb"] = colours
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(vert)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(rec)}\nproperty list uchar int vertex_indices\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    with atomic_path(path, suffix=".ply") as tmp, open(tmp, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(vert.tobytes())
        fh.write(rec.tobytes())


def write_object_plys(out_dir: str | Path, scene: Scene, colours: np.ndarray) -> list[Path]:
    """One PLY per object, ``<out_dir>/<object name>.ply``, scene units, tone-mapped colours.

    Names are made file-safe (other characters become ``_``) and then distinct
    (:func:`harness.io.unique_names`: objects "a b" and "a_b" give ``a_b.ply``, ``a_b-2.ply``).
    """
    from harness.io import unique_names

    paths = []
    names = unique_names([_safe_name(o.name) for o in scene.objects])
    for k, obj in enumerate(scene.objects):
        a, b = scene.object_ranges[k]
        p = Path(out_dir) / f"{names[k]}.ply"
        write_ply(p, obj.mesh.vertices, obj.mesh.faces, colours[a:b])
        paths.append(p)
    return paths


def default_view(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Eye and target (scene units): from near the bounding box's -y side, looking across it.

    ``eye = c + (0, −0.47 e_y, 0.1 e_z)``, ``target = c − (0, 0, 0.1 e_z)`` with ``c`` the
    box centre and ``e`` its extents: inside a room, near its front wall.
    """
    lo, hi = scene.vertices.min(axis=0), scene.vertices.max(axis=0)
    c, e = (lo + hi) / 2, hi - lo
    return c + np.array([0.0, -0.47 * e[1], 0.1 * e[2]]), c - np.array([0.0, 0.0, 0.1 * e[2]])


def render(
    scene: Scene,
    colours: np.ndarray,
    width: int = 640,
    height: int = 480,
    eye: np.ndarray | None = None,
    target: np.ndarray | None = None,
    fov_deg: float = 70.0,
    threads: int = 2,
) -> np.ndarray:
    """Pinhole ray-cast image of per-face colours (flat, unshaded: radiosity is the image).

    Parameters
    ----------
    scene : Scene
    colours : (F, 3) uint8
    width, height : int
    eye, target : (3,) float, optional
        Scene units; default :func:`default_view`. Up is +z.
    fov_deg : float
        Vertical field of view.

    Returns
    -------
    (height, width, 3) uint8
        Front hits in the face's colour, back hits :data:`BACK_COLOUR`, misses black.
    """
    from harness.rays import RayScene

    if eye is None or target is None:
        d_eye, d_target = default_view(scene)
        eye = d_eye if eye is None else eye
        target = d_target if target is None else target
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    fwd = target - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:
        right = np.cross(fwd, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    half = np.tan(np.radians(fov_deg) / 2)
    ys = (1 - 2 * (np.arange(height) + 0.5) / height) * half
    xs = (2 * (np.arange(width) + 0.5) / width - 1) * half * width / height
    gx, gy = np.meshgrid(xs, ys)
    dirs = fwd + gx[..., None] * right + gy[..., None] * up
    dirs = (dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)).reshape(-1, 3)
    mesh = scene.mesh
    origin = (eye - mesh.offset) / mesh.scale
    with RayScene(mesh, threads=threads) as rays:
        face, _ = rays.intersect(np.broadcast_to(origin, dirs.shape), dirs)
    img = np.zeros((len(dirs), 3), np.uint8)
    hit = face >= 0
    front = np.zeros(len(dirs), bool)
    front[hit] = np.einsum("ij,ij->i", dirs[hit], mesh.normals[face[hit]]) < 0
    img[front] = colours[face[front]]
    img[hit & ~front] = BACK_COLOUR
    return img.reshape(height, width, 3)


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Save an (H, W, 3) uint8 image as PNG atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.image

    with atomic_path(path, suffix=".png") as tmp:
        matplotlib.image.imsave(tmp, image, format="png")
    return Path(path)


def write_outputs(
    out_dir: str | Path,
    scene: Scene,
    B: np.ndarray,
    noise: np.ndarray | None = None,
    image: bool = True,
    threads: int = 2,
) -> list[Path]:
    """``faces.csv``, one PLY per object and ``render.png`` (if ``image``) into ``out_dir``."""
    out = Path(out_dir)
    paths = [write_faces_csv(out / "faces.csv", scene, B, noise)]
    colours = tone_map(scene, B)
    paths += write_object_plys(out, scene, colours)
    if image:
        paths.append(write_png(out / "render.png", render(scene, colours, threads=threads)))
    return paths
