"""Conversions between ROS message contents and the robot protocol's arrays.

numpy only, so they are tested without ROS: poses from text and from franka's
``O_T_EE`` transform, ``sensor_msgs/Image`` bytes to RGB, and the square
resize of camera frames.
"""

from __future__ import annotations

import math

import numpy as np

from latentnn.errors import LatentnnError
from latentnn.robot.safety import check_pose


def parse_pose(text: str) -> np.ndarray:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 7:
        raise LatentnnError(f"a pose is 'x,y,z,qx,qy,qz,qw' (7 numbers), got {text!r}")
    return check_pose(np.array(values))


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a 3x3 rotation matrix (Shepperd's method: divide by
    the largest of the four candidate magnitudes, so no branch loses precision)."""
    m = np.asarray(m, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    return check_pose(np.concatenate([np.zeros(3), q]))[3:]


def franka_pose(o_t_ee) -> np.ndarray:
    """Pose float64 [7] from FrankaState.O_T_EE (16 floats, a column-major 4x4 transform)."""
    t = np.asarray(o_t_ee, dtype=np.float64).reshape(4, 4).T  # column-major -> rows
    return np.concatenate([t[:3, 3], matrix_to_quat(t[:3, :3])])


_CHANNELS = {"rgb8": (3, False), "bgr8": (3, True), "rgba8": (4, False), "bgra8": (4, True)}


def image_to_rgb(
    height: int, width: int, encoding: str, step: int, data: bytes, topic: str = "camera"
) -> np.ndarray:
    """sensor_msgs/Image fields -> uint8 [height, width, 3] RGB (rows may be padded: step)."""
    if encoding not in _CHANNELS:
        raise LatentnnError(f"{topic} sends {encoding!r} images; set the camera to rgb8 or bgr8")
    channels, reverse = _CHANNELS[encoding]
    buf = np.frombuffer(data, dtype=np.uint8)
    if height <= 0 or width <= 0 or step < width * channels or buf.size < height * step:
        raise LatentnnError(
            f"{topic}: a {width}x{height} {encoding} image with step {step} "
            f"cannot hold {buf.size} bytes"
        )
    img = buf[: height * step].reshape(height, step)[:, : width * channels]
    img = img.reshape(height, width, channels)[:, :, :3]
    return img[:, :, ::-1] if reverse else img


def resize_square(img: np.ndarray, size: int) -> np.ndarray:
    """uint8 [H, W, 3] -> uint8 [size, size, 3]: centre crop to a square, then area resize.

    Area: each output pixel is the mean of its block of source pixels (blocks of
    floor/ceil(S / size) rows and columns), which does not alias as nearest
    sampling does when e.g. 480 px go down to 64. Upsampling repeats pixels.
    """
    h, w = img.shape[:2]
    s = min(h, w)
    top, left = (h - s) // 2, (w - s) // 2
    crop = img[top : top + s, left : left + s].astype(np.float32)
    edges = (np.arange(size) * s) // size
    counts = np.maximum(np.diff(np.append(edges, s)), 1).astype(np.float32)
    rows = np.add.reduceat(crop, edges, axis=0) / counts[:, None, None]
    out = np.add.reduceat(rows, edges, axis=1) / counts[None, :, None]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
