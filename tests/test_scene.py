"""Scene files: parsing, transforms, procedural room and light, combined arrays, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import real_model_path

from harness.errors import HarnessError
from harness.mesh import check_mesh, from_arrays
from harness.radiosity.scene import (
    SceneObject,
    ceiling_light,
    load_scene,
    make_scene,
    room,
    rotation_matrix,
)

SCENES = Path(__file__).resolve().parents[1] / "configs" / "scenes"

TRI_OBJ = "v 0 1 0\nv 3 1 0\nv 0 1 2\nf 1 2 3\n"


def write_scene(tmp_path: Path, body: str, mesh: str = TRI_OBJ) -> Path:
    (tmp_path / "tri.obj").write_text(mesh)
    p = tmp_path / "scene.toml"
    p.write_text(body)
    return p


LIGHT = """
[[object]]
name = "light"
mesh = "procedural:ceiling_light"
reflectance = 0.0
emission = 1.0
"""


def test_transform_order_scale_rotate_translate(tmp_path, monkeypatch):
    """x' = R(s·x) + t with R = Rz Ry Rx: (0,1,0) -> Rx(90) (0,0,1) -> Ry(90) (1,0,0)."""
    p = write_scene(
        tmp_path,
        """
[[object]]
mesh = "tri.obj"
reflectance = [0.1, 0.2, 0.3]
emission = 2.0
scale = 2.0
rotate_deg = [90.0, 90.0, 0.0]
translate = [10.0, 0.0, 0.0]
""",
    )
    monkeypatch.chdir(tmp_path.parent)  # the mesh path is relative to the scene file
    scene = load_scene(p)
    obj = scene.objects[0]
    assert obj.name == "tri"
    np.testing.assert_allclose(obj.mesh.vertices[0], [12.0, 0.0, 0.0], atol=1e-12)
    R = rotation_matrix([90.0, 90.0, 0.0])
    v = np.array([[0, 1, 0], [3, 1, 0], [0, 1, 2]], float)
    np.testing.assert_allclose(obj.mesh.vertices, 2 * v @ R.T + [10, 0, 0], atol=1e-12)
    # The other order (y first) would give (0, 0, 2) + t: make sure the test can tell them apart.
    assert not np.allclose(obj.mesh.vertices[0], [10.0, 0.0, 2.0])
    np.testing.assert_allclose(obj.reflectance, [0.1, 0.2, 0.3])
    np.testing.assert_allclose(obj.emission, [2.0, 2.0, 2.0])
    np.testing.assert_allclose(scene.areas, [4.0 * 3.0], rtol=1e-12)  # area scales by s²


def test_rotation_matrix_is_rz_ry_rx():
    rx = rotation_matrix([30.0, 0, 0])
    ry = rotation_matrix([0, 40.0, 0])
    rz = rotation_matrix([0, 0, 50.0])
    np.testing.assert_allclose(rotation_matrix([30.0, 40.0, 50.0]), rz @ ry @ rx, atol=1e-15)
    np.testing.assert_allclose(rx @ rx.T, np.eye(3), atol=1e-15)


def test_mesh_file_keeps_its_units_and_flip_swaps_sides(tmp_path):
    body = """
[[object]]
name = "a"
mesh = "tri.obj"
reflectance = 0.5
emission = 1.0
[[object]]
name = "b"
mesh = "tri.obj"
reflectance = 0.5
emission = 0.0
flip = true
"""
    scene = load_scene(write_scene(tmp_path, body))
    np.testing.assert_allclose(scene.objects[0].mesh.vertices.max(axis=0), [3.0, 1.0, 2.0])
    np.testing.assert_allclose(scene.normals[0], -scene.normals[1])
    np.testing.assert_allclose(scene.normals[0], [0.0, -1.0, 0.0])  # (3,0,0) x (0,0,2) / |.|


def test_combined_arrays():
    r, light = room(subdivisions=2), ceiling_light()
    scene = make_scene(
        [
            SceneObject("room", r, np.full(3, 0.5), np.zeros(3)),
            SceneObject("light", light, np.zeros(3), np.array([1.0, 2.0, 3.0])),
        ]
    )
    F0, F1 = r.n_faces, light.n_faces
    np.testing.assert_array_equal(scene.object_ranges, [[0, F0], [F0, F0 + F1]])
    np.testing.assert_array_equal(scene.face_object, [0] * F0 + [1] * F1)
    np.testing.assert_array_equal(scene.local_face, [*range(F0), *range(F1)])
    np.testing.assert_allclose(scene.areas, np.concatenate([r.areas, light.areas]))
    np.testing.assert_allclose(scene.triangles[F0:], light.triangles)
    np.testing.assert_allclose(scene.emission[F0:], np.tile([1.0, 2.0, 3.0], (F1, 1)))
    np.testing.assert_allclose(scene.reflectance[:F0], 0.5)
    m = scene.mesh  # normalised for rays, same faces in the same order
    radius = np.linalg.norm(m.vertices - m.vertices.mean(axis=0), axis=1).max()
    np.testing.assert_allclose(radius, 0.5)
    np.testing.assert_allclose(m.to_model_units(m.vertices), scene.vertices, atol=1e-12)
    np.testing.assert_allclose(m.normals, scene.normals, atol=1e-12)


def test_room_is_closed_inward_and_on_the_floor():
    sx, sy, sz = 4.0, 3.0, 2.5
    r = room((sx, sy, sz), subdivisions=3)
    rep = check_mesh(r)
    assert rep.boundary_edges == 0 and rep.inconsistent_edges == 0 and rep.components == 1
    assert r.n_faces == 6 * 2 * 9
    np.testing.assert_allclose(r.areas.sum(), 2 * (sx * sy + sx * sz + sy * sz))
    np.testing.assert_allclose(r.vertices.min(axis=0), [0, 0, 0])
    c = np.array([sx, sy, sz]) / 2
    assert (np.einsum("ij,ij->i", r.normals, c - r.centroids) > 0).all()  # inward
    # Cauchy: the area-weighted normals of a closed surface sum to zero.
    np.testing.assert_allclose(r.area_normals.sum(axis=0), 0, atol=1e-12)
    left = room((sx, sy, sz), subdivisions=3, sides=["left"])
    np.testing.assert_allclose(left.normals, np.tile([1.0, 0, 0], (18, 1)), atol=1e-15)
    np.testing.assert_allclose(left.areas.sum(), sy * sz)


def test_ceiling_light_faces_down():
    light = ceiling_light(size=(1.0, 0.5), height=2.9, center=(1.0, 2.0), subdivisions=3)
    np.testing.assert_allclose(light.normals, np.tile([0, 0, -1.0], (18, 1)), atol=1e-15)
    np.testing.assert_allclose(light.areas.sum(), 0.5)
    np.testing.assert_allclose(light.centroids.mean(axis=0), [1.0, 2.0, 2.9])


def test_procedural_models_keep_stated_size(tmp_path):
    body = (
        LIGHT
        + """
[[object]]
name = "ball"
mesh = "procedural:sphere"
reflectance = 0.5
emission = 0.0
translate = [1.0, 2.0, 3.0]
[object.params]
subdivisions = 1
radius = 2.0
"""
    )
    scene = load_scene(write_scene(tmp_path, body))
    ball = scene.objects[1].mesh
    np.testing.assert_allclose(np.linalg.norm(ball.vertices - [1, 2, 3], axis=1), 2.0)


def test_shipped_scenes_load():
    for name in ("cornell", "furnace"):
        scene = load_scene(SCENES / f"{name}.toml")
        assert scene.n_faces > 0
        assert (scene.emission.sum(axis=1) > 0).any()
    furnace = load_scene(SCENES / "furnace.toml")
    inward = np.einsum("ij,ij->i", furnace.normals, furnace.centroids) < 0
    assert inward.all()


@pytest.mark.real
@pytest.mark.parametrize(("name", "model"), [("room_buddha", "happy_buddha_100k"),
                                             ("room_bunny", "stanford_bunny_69k")])  # fmt: skip
def test_real_scenes_sit_in_the_room(name, model):
    real_model_path(model)
    scene = load_scene(SCENES / f"{name}.toml")
    statue = scene.objects[-1].mesh
    lo, hi = statue.vertices.min(axis=0), statue.vertices.max(axis=0)
    assert 0.0 < lo[2] < 0.01  # on the floor, not in it (no coplanar contact)
    assert (lo > 0).all() and (hi < [4.0, 4.0, 2.99]).all()


BAD = [
    (
        "colour = 1.0\n",
        r"scene\.toml: object\[0\] \(x\): unknown key\(s\) 'colour' \(valid keys: name",
    ),
    ("reflectance = 1.0\n", r"scene\.toml.*key 'reflectance': values must be in \[0, 1\)"),
    ("reflectance = [0.5, -0.1, 0.5]\n", r"scene\.toml.*key 'reflectance': values must be in"),
    ("reflectance = [0.5, 0.5]\n", r"scene\.toml.*key 'reflectance': expected a number or 3"),
    ("emission = -1.0\n", r"scene\.toml.*key 'emission': values must be finite and >= 0"),
    ("rotate_deg = [1.0, 2.0]\n", r"scene\.toml.*key 'rotate_deg': expected 3 numbers"),
    ('translate = "up"\n', r"scene\.toml.*key 'translate': expected 3 numbers"),
    ("scale = 0.0\n", r"scene\.toml.*key 'scale': must be > 0"),
    ("scale = [1.0, 1.0]\n", r"scene\.toml.*key 'scale': expected 3 numbers"),
    ("flip = 1\n", r"scene\.toml.*key 'flip': expected true or false"),
    ('mesh = "nowhere.ply"\n', r"scene\.toml.*key 'mesh': 'nowhere\.ply' not found"),
    ('mesh = "procedural:teapot"\n', r"scene\.toml.*key 'mesh': unknown procedural:teapot"),
    ('mesh = "procedural:room"\n[object.params]\nwidth = 2\n', r"scene\.toml.*key 'params'"),
]


@pytest.mark.parametrize(("override", "match"), BAD)
def test_bad_object_names_key_and_file(tmp_path, override, match):
    keys = {"name": '"x"', "mesh": '"tri.obj"', "reflectance": "0.5", "emission": "1.0"}
    key = override.split("=")[0].strip()
    lines = [f"{k} = {v}" for k, v in keys.items() if k != key]
    body = "[[object]]\n" + "\n".join(lines) + "\n" + override
    with pytest.raises(HarnessError, match=match):
        load_scene(write_scene(tmp_path, body))


def test_missing_keys_and_scene_level_errors(tmp_path):
    with pytest.raises(HarnessError, match=r"scene\.toml: object\[0\]: missing key 'mesh'"):
        load_scene(write_scene(tmp_path, "[[object]]\nreflectance = 0.5\nemission = 1.0\n"))
    with pytest.raises(HarnessError, match=r"scene\.toml: object\[0\]: missing key 'emission'"):
        load_scene(write_scene(tmp_path, '[[object]]\nmesh = "tri.obj"\nreflectance = 0.5\n'))
    body = '[[object]]\nmesh = "tri.obj"\nreflectance = 0.5\nemission = 0.0\n'
    with pytest.raises(HarnessError, match=r"scene\.toml: key 'emission': no emitter"):
        load_scene(write_scene(tmp_path, body))
    with pytest.raises(HarnessError, match=r"scene\.toml: unknown key\(s\) 'objects' \(valid"):
        load_scene(write_scene(tmp_path, body.replace("[[object]]", "[[objects]]")))
    with pytest.raises(HarnessError, match=r"scene\.toml: the scene has no objects"):
        load_scene(write_scene(tmp_path, 'description = "empty"\n'))
    with pytest.raises(HarnessError, match=r"scene\.toml: key 'name': duplicate object names"):
        load_scene(write_scene(tmp_path, LIGHT + LIGHT))
    with pytest.raises(HarnessError, match=r"nothing\.toml: no such scene file"):
        load_scene(tmp_path / "nothing.toml")
    with pytest.raises(HarnessError, match=r"scene\.toml: invalid TOML"):
        load_scene(write_scene(tmp_path, "[[object]\n"))


def test_make_scene_validates_objects():
    tri = from_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], normalise=False)
    with pytest.raises(HarnessError, match=r"<memory>: object 'a': key 'reflectance'"):
        make_scene([SceneObject("a", tri, np.full(3, 1.0), np.ones(3))])
    with pytest.raises(HarnessError, match=r"<memory>: object 'a': key 'emission'"):
        make_scene([SceneObject("a", tri, np.full(3, 0.5), -np.ones(3))])
