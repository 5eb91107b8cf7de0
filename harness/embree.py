"""Embree 4's C API, called directly from compiled code.

embreex ships Embree 4 (``embreex.libs/libembree4*.so*``) but exposes only
``EmbreeScene.run``: a Python call per batch of closest-hit rays, which copies the
rays in and the hits out (u, v, Ng, ...) every time, with no packets, occlusion
queries or filter callbacks. This module opens the same library with
:mod:`ctypes`, builds a scene with it, and gives numba
kernels direct calls of ``rtcIntersect1``, ``rtcIntersect8`` and ``rtcOccluded1``,
with an optional *filter*: a numba ``cfunc`` that embree calls for every candidate
hit along a ray, which may reject it (traversal goes on) or accept it and shorten
the ray. A query that needs every hit along a ray then costs one traversal.

Layouts from ``embree4/rtcore_ray.h`` (Embree 4.4, checked against the library):
``RTCRayHit`` is 16-byte aligned; the ray is ``org_x, org_y, org_z, tnear, dir_x,
dir_y, dir_z, time, tfar, mask, id, flags`` (words 0–11), the hit ``Ng_x, Ng_y,
Ng_z, u, v, primID, geomID, instID`` (words 12–19). ``RTCRayHit8`` is the same
fields as 8-lane arrays (structure of arrays, 32-byte aligned), with an ``int``
valid mask per lane (-1 active, 0 inactive). A null ``RTCIntersectArguments``
pointer means the defaults (incoherent rays, every feature, no filter). Our
``RTCIntersectArguments`` (:func:`query_args`): ``flags`` (uint32, ``COHERENT =
0x10000``, ``INVOKE_ARGUMENT_FILTER = 0x2``), ``feature_mask`` (uint32, all set),
``context`` (pointer), ``filter`` (pointer), then null callbacks. The filter gets a
pointer to ``RTCFilterFunctionNArguments``: ``valid`` (int*, -1 active), the
geometry's user pointer, ``context``, ``ray`` (``RTCRayN``, the candidate's distance
in its ``tfar``), ``hit`` (``RTCHitN``), ``N`` (lanes); :func:`filter_arguments`
unpacks it. The context we pass starts with embree's ``RTCRayQueryContext``
(instance ids, set invalid) and carries the caller's data after
:data:`CONTEXT_HEADER` bytes. Setting ``valid[i] = 0`` rejects a candidate; leaving it
accepts it, and the filter may then lower the ray's ``tfar`` further. The scene is
built with ``RTC_SCENE_FLAG_FILTER_FUNCTION_IN_ARGUMENTS``.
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
_SCENE_FLAG_FILTER_IN_ARGUMENTS = 1 << 3
INVALID_ID = 0xFFFFFFFF
# Words (float32 / uint32) of an RTCRay; in the structure-of-arrays layouts (RTCRay16,
# the filter's RTCRayN of N lanes) field w of lane i is word w·N + i.
RAY_ORG_X, RAY_ORG_Y, RAY_ORG_Z, RAY_TNEAR = 0, 1, 2, 3
RAY_DIR_X, RAY_DIR_Y, RAY_DIR_Z, RAY_TIME = 4, 5, 6, 7
RAY_TFAR, RAY_MASK, RAY_ID, RAY_FLAGS = 8, 9, 10, 11
RAY_WORDS = 12
"""Words of an ``RTCRay``; the ``RTCHit`` of an ``RTCRayHit`` (``RTCRayHit16``) follows them."""
# Words of an RTCHit (the filter's RTCHitN: field h of lane i is word h·N + i).
HIT_NG_X, HIT_NG_Y, HIT_NG_Z, HIT_U, HIT_V, HIT_PRIM_ID, HIT_GEOM_ID, HIT_INST_ID = range(8)
RAYHIT_WORDS = 32
"""Words (float32/uint32) reserved per ``RTCRayHit`` (it uses 20; room for ``instPrimID``)."""
PACKET = 8
"""Rays per ``rtcIntersect8`` packet. On AVX2 (no AVX-512) embree has packet traversal for
8 rays but none for 16: ``rtcIntersect16`` traces its lanes one by one."""
_PACKET_WORDS = 24 * PACKET
"""Words reserved per ``RTCRayHit8`` (20 fields of 8 lanes; room for ``instPrimID``)."""
_VALID_WORD = _PACKET_WORDS
_ARGS_WORD = _VALID_WORD + 16
_VALID_AT, _ARGS_AT = 4 * _VALID_WORD, 4 * _ARGS_WORD
"""Byte offsets of the valid mask and the arguments in a :func:`packet_buffer` (multiples of 64)."""
_QUERY_COHERENT = 0x10000
_QUERY_FILTER = 0x2
_FEATURES_ALL = 0xFFFFFFFF
CONTEXT_HEADER = 64
"""Bytes reserved for embree's ``RTCRayQueryContext`` at the start of a filter context."""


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


class RtcScene:
    """A committed Embree scene of one triangle geometry (primitive id = triangle index).

    Robust mode, as embreex builds its scenes: embree then avoids the optimisations that let
    rays slip through edges shared by neighbouring triangles. Filter functions may be passed
    with the query arguments.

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
    intersect_packet : int
        Address of ``rtcIntersect8``, for :func:`intersect_packet`.
    occluded : int
        Address of ``rtcOccluded1``, for :func:`occluded1`.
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
        lib.rtcSetSceneFlags(self._scene, _SCENE_FLAG_ROBUST | _SCENE_FLAG_FILTER_IN_ARGUMENTS)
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
        self.intersect_packet = ctypes.cast(lib.rtcIntersect8, _VP).value
        self.occluded = ctypes.cast(lib.rtcOccluded1, _VP).value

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


def _call_codegen(context, builder, signature, args):
    """LLVM for ``void fn(void*, ...)`` at the address ``args[0]``, pointers as 64-bit words."""
    word = ir.IntType(64)
    target = ir.FunctionType(ir.VoidType(), [word] * (len(args) - 1)).as_pointer()
    builder.call(builder.inttoptr(args[0], target), list(args[1:]))
    return context.get_dummy_value()


@intrinsic
def _call3(typingctx, fn, a, b, c):
    """``fn(a, b, c)`` for a C function of three pointer arguments at address ``fn``."""
    return types.void(*[types.uint64] * 4), _call_codegen


@intrinsic
def _call4(typingctx, fn, a, b, c, d):
    """``fn(a, b, c, d)`` for a C function of four pointer arguments at address ``fn``."""
    return types.void(*[types.uint64] * 5), _call_codegen


@numba.njit(cache=True, nogil=True)
def aligned(n, dtype, align):
    """``n`` zeroed elements of ``dtype`` starting at a multiple of ``align`` bytes, and
    their address."""
    raw = np.zeros(n + align, dtype)
    addr = np.int64(raw.ctypes.data)  # int64 arithmetic: uint64 with int64 would go float
    off = ((align - addr % align) % align) // raw.itemsize
    return raw[off : off + n], np.uint64(addr + off * raw.itemsize)


@numba.njit(cache=True, nogil=True)
def query_args(u, word, filter_fn, context, coherent):
    """Write ``RTCIntersectArguments`` into ``u[word : word + 16]`` (uint32, 64-byte aligned):
    ``filter_fn`` (a cfunc address, or 0 for none) called with ``context`` (an address)."""
    u[word : word + 16] = 0
    u[word] = (_QUERY_COHERENT if coherent else 0) | (_QUERY_FILTER if filter_fn else 0)
    u[word + 1] = _FEATURES_ALL
    for half, value in ((2, context), (4, filter_fn)):
        u[word + half] = np.uint32(value & 0xFFFFFFFF)
        u[word + half + 1] = np.uint32(value >> 32)


@numba.njit(cache=True, nogil=True)
def packet_buffer(filter_fn, context):
    """An ``RTCRayHit8``, its valid mask and coherent-query arguments (with ``filter_fn``
    and ``context``, see :func:`query_args`) in one 64-byte-aligned allocation (so no
    part is freed while another is in use).

    Returns ``(f, u, valid, addr)``: the float32 and uint32 views of the whole buffer, the
    (PACKET,) int32 mask (a view into it) and the buffer's address. The packet starts at
    ``addr``, the mask at ``addr + _VALID_AT``, the arguments at ``addr + _ARGS_AT``.
    """
    f, addr = aligned(_ARGS_WORD + 16, np.float32, 64)
    u = f.view(np.uint32)
    query_args(u, _ARGS_WORD, filter_fn, context, True)
    return f, u, f[_VALID_WORD : _VALID_WORD + PACKET].view(np.int32), addr


@numba.njit(cache=True, nogil=True)
def set_lane(f, u, valid, lane, ox, oy, oz, dx, dy, dz, tfar):  # noqa: PLR0913 (a ray in scalars)
    """Put one float32 ray (``tnear = 0``, ``id = lane``) into lane ``lane`` of a
    :func:`packet_buffer`."""
    n = PACKET
    f[RAY_ORG_X * n + lane], f[RAY_ORG_Y * n + lane], f[RAY_ORG_Z * n + lane] = ox, oy, oz
    f[RAY_TNEAR * n + lane] = 0.0
    f[RAY_DIR_X * n + lane], f[RAY_DIR_Y * n + lane], f[RAY_DIR_Z * n + lane] = dx, dy, dz
    f[RAY_TIME * n + lane] = 0.0
    f[RAY_TFAR * n + lane] = tfar
    u[RAY_MASK * n + lane], u[RAY_ID * n + lane], u[RAY_FLAGS * n + lane] = INVALID_ID, lane, 0
    u[(RAY_WORDS + HIT_PRIM_ID) * n + lane] = INVALID_ID
    u[(RAY_WORDS + HIT_GEOM_ID) * n + lane] = INVALID_ID
    valid[lane] = -1


@numba.njit(cache=True, nogil=True)
def intersect_packet(fn, scene, valid, addr, m):
    """Closest hits of the rays in lanes 0..m-1 of a :func:`packet_buffer` at ``addr`` (the
    other lanes are masked off); the filter of the arguments sees every candidate hit."""
    for lane in range(m, PACKET):
        valid[lane] = 0
    valid_addr, args_addr = addr + np.uint64(_VALID_AT), addr + np.uint64(_ARGS_AT)
    _call4(np.uint64(fn), valid_addr, np.uint64(scene), addr, args_addr)


@numba.njit(cache=True, nogil=True)
def rayhit_buffer():
    """A 16-byte-aligned ``RTCRayHit``: its float32 view, uint32 view and address."""
    f, addr = aligned(RAYHIT_WORDS, np.float32, 16)
    return f, f.view(np.uint32), addr


@numba.njit(cache=True, nogil=True)
def _set_ray(f, u, ox, oy, oz, dx, dy, dz, tfar):
    """One float32 ray (``tnear = 0``, every mask bit, id 0) into an ``RTCRay``."""
    f[RAY_ORG_X], f[RAY_ORG_Y], f[RAY_ORG_Z], f[RAY_TNEAR] = ox, oy, oz, 0.0
    f[RAY_DIR_X], f[RAY_DIR_Y], f[RAY_DIR_Z], f[RAY_TIME] = dx, dy, dz, 0.0
    f[RAY_TFAR] = tfar
    u[RAY_MASK], u[RAY_ID], u[RAY_FLAGS] = INVALID_ID, 0, 0


@numba.njit(cache=True, nogil=True)
def intersect1(fn, scene, f, u, addr, ox, oy, oz, dx, dy, dz, tfar):  # noqa: PLR0913 (a ray in scalars)
    """Closest hit of one float32 ray (``tnear = 0``) within ``tfar``.

    ``fn``, ``scene``: :attr:`RtcScene.intersect`, :attr:`RtcScene.handle`; ``f``, ``u``,
    ``addr``: a :func:`rayhit_buffer`. Returns the primitive id (-1 on a miss) and the
    float32 hit distance (``tfar`` on a miss).
    """
    _set_ray(f, u, ox, oy, oz, dx, dy, dz, tfar)
    u[RAY_WORDS + HIT_PRIM_ID], u[RAY_WORDS + HIT_GEOM_ID] = INVALID_ID, INVALID_ID
    _call3(np.uint64(fn), np.uint64(scene), addr, np.uint64(0))
    if u[RAY_WORDS + HIT_GEOM_ID] == INVALID_ID:
        return -1, f[RAY_TFAR]
    return np.int64(u[RAY_WORDS + HIT_PRIM_ID]), f[RAY_TFAR]


@numba.njit(cache=True, nogil=True)
def occlusion_buffer(filter_fn, context):
    """An ``RTCRay`` and its query arguments (:func:`query_args`, incoherent) in one aligned
    allocation: ``(f, u, addr)``; the arguments start at ``addr + 64``."""
    f, addr = aligned(32, np.float32, 64)
    u = f.view(np.uint32)
    query_args(u, 16, filter_fn, context, False)
    return f, u, addr


@numba.njit(cache=True, nogil=True)
def occluded1(fn, scene, f, u, addr, ox, oy, oz, dx, dy, dz, tfar):  # noqa: PLR0913 (a ray in scalars)
    """Whether one float32 ray (``tnear = 0``) within ``tfar`` hits anything the buffer's
    filter accepts. ``fn``: :attr:`RtcScene.occluded`; ``f``, ``u``, ``addr``: an
    :func:`occlusion_buffer`."""
    _set_ray(f, u, ox, oy, oz, dx, dy, dz, tfar)
    _call3(np.uint64(fn), np.uint64(scene), addr, addr + np.uint64(64))
    return f[RAY_TFAR] == -np.inf


def _pointer_to(nbtype):
    @intrinsic
    def pointer(typingctx, addr):
        sig = types.CPointer(nbtype)(types.int64)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

        return sig, codegen

    return pointer


ptr_i64 = _pointer_to(types.int64)
ptr_f64 = _pointer_to(types.float64)
ptr_i32 = _pointer_to(types.int32)
ptr_u32 = _pointer_to(types.uint32)
ptr_f32 = _pointer_to(types.float32)
ptr_i8 = _pointer_to(types.int8)
"""Typed pointers from addresses, for :func:`numba.carray` views inside filters."""


@numba.njit(cache=True)
def filter_arguments(args):
    """Unpack ``RTCFilterFunctionNArguments`` at address ``args``.

    Returns ``(valid, context, ray_f, ray_u, hit_u, n)``: the (n,) int32 valid mask, the
    context's address, the ``RTCRayN`` as (12·n,) float32 and uint32 (lane ``i``'s field
    ``w`` at ``w·n + i``: ``tfar`` at ``RAY_TFAR·n + i``) and the ``RTCHitN`` as (7·n,)
    uint32 (``primID`` at ``HIT_PRIM_ID·n + i``).
    """
    a = numba.carray(ptr_i64(args), 6)
    n = a[5] & 0xFFFFFFFF
    valid = numba.carray(ptr_i32(a[0]), n)
    ray_f = numba.carray(ptr_f32(a[3]), RAY_WORDS * n)
    ray_u = numba.carray(ptr_u32(a[3]), RAY_WORDS * n)
    hit_u = numba.carray(ptr_u32(a[4]), HIT_INST_ID * n)  # up to geomID
    return valid, a[2], ray_f, ray_u, hit_u, n
