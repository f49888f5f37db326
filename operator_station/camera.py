"""Kinect v1 camera maths shared by the sources and the marker detector (docs/design.md).

* Raw 11-bit disparity ↔ metres: ``z = 1 / (raw · A + B)`` with ``A = −0.0030711016``,
  ``B = 3.3309495161``; raw 2047 means "no reading". Depth in metres is float32 with NaN
  for no reading.
* Pinhole back-projection ``X = (u − cx) z / fx``, ``Y = (v − cy) z / fy``, ``Z = z`` (z is
  the depth along the optical axis, as the Kinect measures it).
* Registration: warping a depth image from the depth (IR) camera into the colour camera
  (or back, for recordings) with the configured intrinsics and extrinsic; the nearest
  surface wins where several depth pixels land on one colour pixel.
"""

from __future__ import annotations

import numpy as np

from operator_station.config import CameraConfig, CameraIntrinsics

DISPARITY_A = -0.0030711016
DISPARITY_B = 3.3309495161
RAW_NO_READING = 2047
MAX_RANGE_M = 10.0


def _raw_lut() -> np.ndarray:
    raw = np.arange(2048, dtype=np.float64)
    denom = raw * DISPARITY_A + DISPARITY_B
    with np.errstate(divide="ignore"):
        z = np.where(denom > 1.0 / MAX_RANGE_M, 1.0 / denom, np.nan)
    z[RAW_NO_READING] = np.nan
    return z.astype(np.float32)


#: metres for each raw disparity value 0..2047 (NaN: no reading or beyond ``MAX_RANGE_M``)
RAW_TO_METRES = _raw_lut()


def depth_from_raw(raw: np.ndarray) -> np.ndarray:
    """Metres (float32, NaN = no reading) of an array of raw 11-bit disparities."""
    return RAW_TO_METRES[np.minimum(raw, RAW_NO_READING)]


def raw_from_depth(depth_m: np.ndarray) -> np.ndarray:
    """Raw 11-bit disparity (uint16) nearest to each depth; NaN or out of range → 2047.

    The inverse of :func:`depth_from_raw` up to the quantisation step (≈ 3 mm at 1 m).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        raw = np.rint((1.0 / depth_m - DISPARITY_B) / DISPARITY_A)
    ok = np.isfinite(raw) & (raw >= 0) & (raw < RAW_NO_READING)
    return np.where(ok, raw, RAW_NO_READING).astype(np.uint16)


def back_project(u, v, z, intr: CameraIntrinsics) -> np.ndarray:
    """3D points (…, 3) in the camera frame of pixels (u, v) at depth z (metres)."""
    u, v, z = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (u, v, z)))
    return np.stack([(u - intr.cx) * z / intr.fx, (v - intr.cy) * z / intr.fy, z], axis=-1)


def project(points_m: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """Pixel coordinates (…, 2) of 3D points (…, 3) in the camera frame."""
    p = np.asarray(points_m, dtype=np.float64)
    z = p[..., 2]
    return np.stack([intr.fx * p[..., 0] / z + intr.cx, intr.fy * p[..., 1] / z + intr.cy], axis=-1)


def _pixel_rays(intr: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    u = (np.arange(intr.width, dtype=np.float32) - intr.cx) / intr.fx
    v = (np.arange(intr.height, dtype=np.float32) - intr.cy) / intr.fy
    return u[None, :], v[:, None]


def register_depth(depth_m: np.ndarray, src: CameraIntrinsics, dst: CameraIntrinsics,
                   R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Warp ``depth_m`` seen by camera ``src`` into camera ``dst``, where ``p_dst = R p_src + t``.

    Each valid source pixel is back-projected, moved, projected to the nearest destination
    pixel; the nearest surface wins (z-buffer). Destination pixels nothing lands on are NaN
    (as the Kinect's own registration leaves them).
    """
    R = np.asarray(R, dtype=np.float32)
    t = np.asarray(t, dtype=np.float32)
    if np.allclose(R, np.eye(3)) and not t.any() and src == dst:
        return depth_m.astype(np.float32, copy=True)
    ru, rv = _pixel_rays(src)
    valid = np.isfinite(depth_m)
    z = depth_m[valid]
    vv, uu = np.nonzero(valid)
    xs = ru[0, uu] * z
    ys = rv[vv, 0] * z
    X = R[0, 0] * xs + R[0, 1] * ys + R[0, 2] * z + t[0]
    Y = R[1, 0] * xs + R[1, 1] * ys + R[1, 2] * z + t[1]
    Z = R[2, 0] * xs + R[2, 1] * ys + R[2, 2] * z + t[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u2 = np.rint(dst.fx * X / Z + dst.cx)
        v2 = np.rint(dst.fy * Y / Z + dst.cy)
    inside = (Z > 0) & (u2 >= 0) & (u2 < dst.width) & (v2 >= 0) & (v2 < dst.height)
    flat = (v2[inside] * dst.width + u2[inside]).astype(np.intp)
    out = np.full(dst.height * dst.width, np.inf, dtype=np.float32)
    np.minimum.at(out, flat, Z[inside].astype(np.float32))
    out[np.isinf(out)] = np.nan
    return out.reshape(dst.height, dst.width)


def color_from_rgb_bytes(buffer: bytes, intr: CameraIntrinsics) -> np.ndarray:
    """BGR image (h, w, 3) uint8 of a packed 24-bit RGB buffer (Kinect ``FREENECT_VIDEO_RGB``)."""
    rgb = np.frombuffer(buffer, dtype=np.uint8, count=intr.height * intr.width * 3)
    return np.ascontiguousarray(rgb.reshape(intr.height, intr.width, 3)[:, :, ::-1])


def depth_from_raw_bytes(buffer: bytes, intr: CameraIntrinsics) -> np.ndarray:
    """Metres (h, w) float32 of a little-endian uint16 11-bit disparity buffer
    (Kinect ``FREENECT_DEPTH_11BIT``); values ≥ 2047 are no reading."""
    raw = np.frombuffer(buffer, dtype="<u2", count=intr.height * intr.width)
    return depth_from_raw(raw.reshape(intr.height, intr.width))


def register_to_color(depth_m: np.ndarray, camera: CameraConfig) -> np.ndarray:
    """Depth seen by the IR camera → registered to the colour image."""
    e = camera.depth_to_color
    return register_depth(depth_m, camera.depth, camera.color, e.rotation(), np.asarray(e.translation_m))


def unregister_from_color(depth_m: np.ndarray, camera: CameraConfig) -> np.ndarray:
    """The inverse: colour-registered depth → as the IR camera sees it (for recordings)."""
    R, t = camera.depth_to_color.inverse()
    return register_depth(depth_m, camera.color, camera.depth, R, t)
