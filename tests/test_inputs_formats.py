"""Mesh files: every format gives the same mesh and the same Table 4; valid variants load.

One model (the procedural teacup, coordinates rounded to float32 so that every format
stores them exactly) is written as PLY (ASCII and binary), OBJ (with and without
``usemtl`` groups), binary and ASCII STL, OFF and GLB; each must load to the same
triangles in the same order and give the identical Table 4 row.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest

from harness import procedural
from harness.config import Config, DirectionsConfig, VpaConfig
from harness.mesh import check_mesh, load_mesh
from harness.pipeline import run_exceptions


def teacup32():
    m = procedural.teacup(normalise=False)
    return m.vertices.astype(np.float32).astype(np.float64), m.faces


def write_ply_ascii(path, v, f):
    head = (
        f"ply\nformat ascii 1.0\nelement vertex {len(v)}\nproperty double x\n"
        f"property double y\nproperty double z\nelement face {len(f)}\n"
        "property list uchar int vertex_indices\nend_header\n"
    )
    body = "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in v.tolist())
    body += "".join(f"3 {a} {b} {c}\n" for a, b, c in f.tolist())
    path.write_text(head + body)


def write_ply_binary(path, v, f, endian="<"):
    fmt = "binary_little_endian" if endian == "<" else "binary_big_endian"
    head = (
        f"ply\nformat {fmt} 1.0\nelement vertex {len(v)}\nproperty float x\n"
        f"property float y\nproperty float z\nelement face {len(f)}\n"
        "property list uchar int vertex_indices\nend_header\n"
    )
    rec = np.empty(len(f), dtype=[("n", "u1"), ("v", endian + "i4", 3)])
    rec["n"], rec["v"] = 3, f
    path.write_bytes(head.encode() + v.astype(endian + "f4").tobytes() + rec.tobytes())


def write_obj(path, v, f, materials=0):
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in v.tolist()]
    for k, (a, b, c) in enumerate(f.tolist()):
        if materials and k % (len(f) // materials + 1) == 0:
            lines.append(f"usemtl m{k}")
        lines.append(f"f {a + 1} {b + 1} {c + 1}")
    path.write_text("\n".join(lines) + "\n")


def write_off(path, v, f):
    lines = ["OFF", f"{len(v)} {len(f)} 0", *(f"{x!r} {y!r} {z!r}" for x, y, z in v.tolist())]
    lines += [f"3 {a} {b} {c}" for a, b, c in f.tolist()]
    path.write_text("\n".join(lines) + "\n")


def write_stl_binary(path, v, f):
    t = v[f].astype("<f4")
    n = np.zeros((len(f), 3), "<f4")
    rec = np.empty(len(f), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["n"], rec["v"], rec["a"] = n, t, 0
    path.write_bytes(b"\0" * 80 + struct.pack("<I", len(f)) + rec.tobytes())


def write_stl_ascii(path, v, f):
    out = ["solid cup"]
    for tri in v[f].tolist():
        out += ["facet normal 0 0 0", "outer loop"]
        out += [f"vertex {x!r} {y!r} {z!r}" for x, y, z in tri]
        out += ["endloop", "endfacet"]
    path.write_text("\n".join([*out, "endsolid cup"]) + "\n")


def write_glb(path, v, f):
    import trimesh

    trimesh.Trimesh(v, f, process=False).export(path)


WRITERS = {
    "ply_ascii.ply": write_ply_ascii,
    "ply_binary.ply": write_ply_binary,
    "ply_big.ply": lambda p, v, f: write_ply_binary(p, v, f, ">"),
    "plain.obj": write_obj,
    "materials.obj": lambda p, v, f: write_obj(p, v, f, materials=7),
    "binary.stl": write_stl_binary,
    "ascii.stl": write_stl_ascii,
    "mesh.off": write_off,
    "mesh.glb": write_glb,
}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("formats")
    v, f = teacup32()
    out = {}
    for name, writer in WRITERS.items():
        writer(folder / name, v, f)
        out[name] = folder / name
    return out


@pytest.mark.parametrize("name", list(WRITERS))
def test_every_format_keeps_the_triangles_and_their_order(files, name):
    v, f = teacup32()
    m = load_mesh(files[name], normalise=False)
    np.testing.assert_array_equal(m.vertices[m.faces], v[f])
    report = check_mesh(m)
    assert report.components == 1
    assert report.boundary_edges == 0
    if name.endswith(".stl"):  # every corner stored separately: welded back to the PLY's count
        assert len(m.vertices) == len(v)
        assert m.welded == 3 * len(f) - len(v)
        assert f"{m.welded} exactly coincident vertices welded" in report.warnings()[0]


def test_same_table4_from_every_format(files):
    cfg = Config(
        experiment="exceptions",
        name="formats",
        directions=DirectionsConfig(count=64),
        vpa=VpaConfig(threads=1),
    )
    rows = {}
    for name, path in files.items():
        summary, _, _ = run_exceptions(load_mesh(path), cfg, progress=False)
        rows[name] = {k: v for k, v in summary.items() if k not in ("model", "seconds")}
        rows[name].pop("hierarchy_cached")
    ref = rows["ply_binary.ply"]
    assert ref["pct_gt_0"] > 0  # the teacup has exceptions: a real comparison
    for name, row in rows.items():
        assert row == ref, name


# ---- valid PLY variants that must load ------------------------------------------------


def _ply(tmp_path, header_props, face_rows, vertex_rows, name="v.ply"):
    head = (
        f"ply\nformat ascii 1.0\ncomment a test\nelement vertex {len(vertex_rows)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        f"element face {len(face_rows)}\n{header_props}end_header\n"
    )
    p = tmp_path / name
    p.write_text(head + "".join(r + "\n" for r in vertex_rows + face_rows))
    return p


SQUARE = ["0 0 0", "1 0 0", "1 1 0", "0 1 0", "2 0 0"]


def test_ply_mixed_polygon_sizes_per_face_colours_and_property_before_the_list(tmp_path):
    p = _ply(
        tmp_path,
        "property uchar flags\nproperty list uchar int vertex_indices\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n",
        ["7 4 0 1 2 3 255 0 0", "1 3 1 4 2 0 255 0"],
        SQUARE,
    )
    m = load_mesh(p, normalise=False)
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [0, 2, 3], [1, 4, 2]])
    np.testing.assert_array_equal(m.source_face, [0, 0, 1])


def test_binary_ply_mixed_sizes_and_extra_element(tmp_path):
    head = (
        "ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\n"
        "property float y\nproperty float z\nelement face 2\nproperty int flags\n"
        "property list uchar int vertex_indices\nproperty uchar red\n"
        "element edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n"
    )
    v = np.array([[float(x) for x in r.split()] for r in SQUARE], "<f4").tobytes()
    faces = struct.pack("<iB4iB", 9, 4, 0, 1, 2, 3, 1) + struct.pack("<iB3iB", 9, 3, 1, 4, 2, 2)
    p = tmp_path / "b.ply"
    p.write_bytes(head.encode() + v + faces + struct.pack("<2i", 0, 1))
    m = load_mesh(p, normalise=False)
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [0, 2, 3], [1, 4, 2]])


def test_obj_with_texture_and_normal_indices_and_negative_indices(tmp_path):
    p = tmp_path / "t.obj"
    p.write_text(
        "mtllib x.mtl\no a\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n"
        "g one\nusemtl red\nf 1/1/1 2/1/1 3/1/1\nusemtl blue\nf -4//1 -2//1 -1//1\n"
    )
    m = load_mesh(p, normalise=False)
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [0, 2, 3]])
    assert check_mesh(m).components == 1


def test_byte_order_marks_and_crlf_are_not_content(tmp_path):
    obj = tmp_path / "bom.obj"
    obj.write_bytes(b"\xef\xbb\xbfv 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nf 1 2 3\r\n")
    off = tmp_path / "bom.off"
    off.write_bytes(b"\xef\xbb\xbfOFF\r\n3 1 0\r\n0 0 0\r\n1 0 0\r\n0 1 0\r\n3 0 1 2\r\n")
    stl = tmp_path / "bom.stl"
    stl.write_bytes(
        b"\xef\xbb\xbfsolid a\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n"
        b"vertex 0 1 0\nendloop\nendfacet\nendsolid a\n"
    )
    for p in (obj, off, stl):
        m = load_mesh(p, normalise=False)
        np.testing.assert_array_equal(m.vertices[m.faces[0]], [[0, 0, 0], [1, 0, 0], [0, 1, 0]])


def test_off_variants(tmp_path):
    p = tmp_path / "c.off"
    p.write_text(
        "COFF 4 1 0\n# comment\n0 0 0 1 1 1 1\n1 0 0 1 1 1 1\n1 1 0 1 1 1 1\n"
        "0 1 0 1 1 1 1\n4 0 1 2 3 255 0 0\n"
    )
    m = load_mesh(p, normalise=False)
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [0, 2, 3]])


def test_extreme_but_finite_coordinates_normalise_like_unit_ones():
    v, f = teacup32()
    ref = load_mesh_arrays(v, f)
    for s in (1e200, 1e-200, 2.0**900, 2.0**-1000):
        m = load_mesh_arrays(v * s, f)
        assert (m.areas > 0).all()
        np.testing.assert_allclose(m.vertices, ref.vertices, rtol=0, atol=1e-12)
        assert m.scale == pytest.approx(ref.scale * s, rel=1e-12)


def load_mesh_arrays(v, f):
    from harness.mesh import from_arrays

    return from_arrays(v, f, name="x")
