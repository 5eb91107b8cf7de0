"""Embree 4's C API, called directly from compiled code.

embreex ships Embree 4 (``embreex.libs/libembree4*.so*``) but exposes only
``EmbreeScene.run``: a Python call per batch of rays, which copies the rays in and
the hits out (u, v, Ng, ...) every time. A multi-hit walk calls it once per round,
so a walk spends a third of its time around embree rather than in it. This module
opens the same library with :mod:`ctypes`, builds a scene with it, and gives numba
kernels :func:`intersect1`, a direct ``rtcIntersect1`` call: a whole walk then runs in
one GIL-free loop per ray.

Layouts from ``embree4/rtcore_ray.h`` (Embree 4.4, checked against the library):
``RTCRayHit`` is 16-byte aligned; the ray is ``org_x, org_y, org_z, tnear, dir_x,
dir_y, dir_z, time, tfar, mask, id, flags`` (words 0–11), the hit ``Ng_x, Ng_y,
Ng_z, u, v, primID, geomID, instID`` (words 12–19). A null ``RTCIntersectArguments``
pointer means the defaults (incoherent rays, every feature, no filter).
"""

from __future__ import annotations

import ctypes
import glob
import os
from functools import cache

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from harness.errors import HarnessError

_VP = ctypes.c_void_p
_GEOMETRY_TRIANGLE = 0
_BUFFER_INDEX, _BUFFER_VERTEX = 0, 1
_FORMAT_UINT3, _FORMAT_FLOAT3 = 0x5003, 0x9003
_SCENE_FLAG_ROBUST = 1 << 2
INVALID_ID = 0xFFFFFFFF
RAYHIT_WORDS = 32
"""Words (float32/uint32) reserved per ``RTCRayHit`` (it uses 20; room for ``instPrimID``)."""


@cache
def _library() -> ctypes.CDLL:
    """The Embree 4 library bundled with embreex, with the signatures used here."""
    import embreex

    where = os.path.join(os.path.dirname(os.path.dirname(embreex.__file__)), "embreex.libs")
    found = sorted(glob.glob(os.path.join(where, "libembree4*")))
    if not found:
        raise HarnessError(f"rays: no Embree 4 library in {where} (embreex's bundled copy)")
    lib = ctypes.CDLL(found[0])
    for name, res, args in (
        ("rtcNewDevice", _VP, [ctypes.c_char_p]),
        ("rtcReleaseDevice", None, [_VP]),
        ("rtcGetDeviceError", ctypes.c_int, [_VP]),
        ("rtcNewScene", _VP, [_VP]),
        ("rtcReleaseScene", None, [_VP]),
        ("rtcCommitScene", None, [_VP]),
        ("rtcSetSceneFlags", None, [_VP, ctypes.c_int]),
        ("rtcNewGeometry", _VP, [_VP, ctypes.c_int]),
        ("rtcSetNewGeometryBuffer", _VP, [_VP, ctypes.c_int, ctypes.c_uint, ctypes.c_int,
                                          ctypes.c_size_t, ctypes.c_size_t]),
        ("rtcCommitGeometry", None, [_VP]),
        ("rtcAttachGeometry", ctypes.c_uint, [_VP, _VP]),
        ("rtcReleaseGeometry", None, [_VP]),
    ):  # fmt: skip
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    return lib


class Scene:
    """A committed Embree scene of one triangle geometry (primitive id = triangle index).

    Robust (watertight) mode, as embreex builds its scenes: a ray through an edge shared by
    two triangles hits one of them, so a multi-hit walk cannot slip through a closed surface.

    Parameters
    ----------
    triangles : (n, 3, 3) float
        Cast to float32 (embree's only vertex type).

    Attributes
    ----------
    handle : int
        ``RTCScene`` pointer, for :func:`intersect1`.
    intersect : int
        Address of ``rtcIntersect1``, for :func:`intersect1`.
    """

    def __init__(self, triangles: np.ndarray) -> None:
        self._lib = lib = _library()
        self._device = self._scene = None
        tri = np.ascontiguousarray(triangles, dtype=np.float32).reshape(-1, 3)
        n = len(tri) // 3
        self._device = lib.rtcNewDevice(None)
        if not self._device:
            raise HarnessError("rays: embree could not create a device")
        self._scene = lib.rtcNewScene(self._device)
        lib.rtcSetSceneFlags(self._scene, _SCENE_FLAG_ROBUST)
        geom = lib.rtcNewGeometry(self._device, _GEOMETRY_TRIANGLE)
        vbuf = lib.rtcSetNewGeometryBuffer(geom, _BUFFER_VERTEX, 0, _FORMAT_FLOAT3, 12, 3 * n)
        ibuf = lib.rtcSetNewGeometryBuffer(geom, _BUFFER_INDEX, 0, _FORMAT_UINT3, 12, n)
        if n:
            ctypes.memmove(vbuf, tri.ctypes.data, tri.nbytes)
            idx = np.arange(3 * n, dtype=np.uint32)
            ctypes.memmove(ibuf, idx.ctypes.data, idx.nbytes)
        lib.rtcCommitGeometry(geom)
        lib.rtcAttachGeometry(self._scene, geom)
        lib.rtcReleaseGeometry(geom)
        lib.rtcCommitScene(self._scene)
        err = lib.rtcGetDeviceError(self._device)
        if err:
            self.close()
            raise HarnessError(f"rays: embree failed to build the scene (error {err})")
        self.handle = int(self._scene)
        self.intersect = ctypes.cast(lib.rtcIntersect1, _VP).value

    def close(self) -> None:
        """Release the scene and its device."""
        lib = self._lib
        if self._scene:
            lib.rtcReleaseScene(self._scene)
            self._scene = None
        if self._device:
            lib.rtcReleaseDevice(self._device)
            self._device = None

    def __del__(self) -> None:
        self.close()


@intrinsic
def _call3(typingctx, fn, a, b, c):
    """``fn(a, b, c)`` for a C function ``void fn(void*, void*, void*)`` at address ``fn``."""
    sig = types.void(types.uint64, types.uint64, types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        word = ir.IntType(64)
        target = builder.inttoptr(args[0], ir.FunctionType(ir.VoidType(), [word] * 3).as_pointer())
        builder.call(target, list(args[1:]))
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(cache=True, nogil=True)
def rayhit_buffer():
    """A 16-byte-aligned ``RTCRayHit``: its float32 view, uint32 view and address."""
    raw = np.empty(RAYHIT_WORDS + 4, np.float32)
    addr = raw.ctypes.data
    off = ((16 - addr % 16) % 16) // 4
    f = raw[off : off + RAYHIT_WORDS]
    return f, f.view(np.uint32), np.uint64(addr + 4 * off)


@numba.njit(cache=True, nogil=True)
def intersect1(fn, scene, f, u, addr, ox, oy, oz, dx, dy, dz, tfar):
    """Closest hit of one float32 ray (``tnear = 0``) within ``tfar``.

    ``fn``, ``scene``: :attr:`Scene.intersect`, :attr:`Scene.handle`; ``f``, ``u``,
    ``addr``: a :func:`rayhit_buffer`. Returns the primitive id (-1 on a miss) and the
    float32 hit distance (``tfar`` on a miss).
    """
    f[0], f[1], f[2], f[3] = ox, oy, oz, 0.0
    f[4], f[5], f[6], f[7] = dx, dy, dz, 0.0
    f[8] = tfar
    u[9], u[10], u[11] = INVALID_ID, 0, 0
    u[17], u[18] = INVALID_ID, INVALID_ID
    _call3(np.uint64(fn), np.uint64(scene), addr, np.uint64(0))
    if u[18] == INVALID_ID:
        return -1, f[8]
    return np.int64(u[17]), f[8]
