"""Pixel success detectors: reward an episode by the colour content of one camera.

The paper's real-robot tasks have no simulator to ask for success; an episode
succeeds when enough pixels of one camera image have the goal's colour (goal
patch: > 25% blue pixels in the wrist camera; block reaching: > 65% red
pixels in the bottom half of the wrist camera). :func:`detect` measures that
fraction inside a rectangular region and compares it with a threshold.

Colours are ranges in HSV (matplotlib's conversion): hue in degrees
``[0, 360]``, saturation and value in ``[0, 1]``. A hue range whose low end is
above its high end wraps through 0, so red can be ``340 .. 20``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from matplotlib.colors import rgb_to_hsv

from latentnn.errors import LatentnnError

#: cameras of the ``[6, H, W]`` observation: 0 in channels 0-2, 1 (wrist) in 3-5
NUM_CAMERAS = 2
WRIST_CAMERA = 1


@dataclass(frozen=True)
class DetectorConfig:
    """A pixel-colour success test on one camera (see the module docstring)."""

    camera: int = WRIST_CAMERA
    """Camera of the ``[6, H, W]`` observation: 0 (channels 0-2) or 1 (channels 3-5,
    the wrist camera on robosuite tasks). Ignored for a single ``[H, W, 3]`` image."""
    region: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 1.0)
    """(top, bottom, left, right) of the counted rectangle as fractions of the image
    height and width, 0 at the top/left edge; ``(0.5, 1, 0, 1)`` is the bottom half."""
    hue_low: float = 0.0
    """Lowest hue counted, degrees in [0, 360]."""
    hue_high: float = 360.0
    """Highest hue counted, degrees in [0, 360]; below ``hue_low`` the range wraps
    through 0 (red: ``hue_low=340, hue_high=20``)."""
    sat_min: float = 0.0
    """Lowest saturation counted, in [0, 1] (excludes greys and whites)."""
    val_min: float = 0.0
    """Lowest value (brightness) counted, in [0, 1] (excludes near-black pixels)."""
    threshold: float = 0.5
    """Success when the counted fraction of region pixels is strictly above this, in [0, 1]."""

    def validate(self) -> DetectorConfig:
        """Return ``self`` if every field is in range, else raise one clear error."""
        if isinstance(self.camera, bool) or self.camera not in range(NUM_CAMERAS):
            raise LatentnnError(f"detector camera must be 0 or 1, got {self.camera!r}")
        if not isinstance(self.camera, (int, np.integer)):
            raise LatentnnError(f"detector camera must be the integer 0 or 1, got {self.camera!r}")
        region = tuple(self.region) if isinstance(self.region, (tuple, list)) else ()
        if len(region) != 4 or not all(_is_number(x) for x in region):
            raise LatentnnError(
                f"detector region must be four numbers (top, bottom, left, right), "
                f"got {self.region!r}"
            )
        top, bottom, left, right = region
        if not (0.0 <= top < bottom <= 1.0 and 0.0 <= left < right <= 1.0):
            raise LatentnnError(
                f"detector region {region!r} must satisfy 0 <= top < bottom <= 1 "
                "and 0 <= left < right <= 1 (fractions of the image height and width)"
            )
        for name, high, unit in (
            ("hue_low", 360.0, " degrees"),
            ("hue_high", 360.0, " degrees"),
            ("sat_min", 1.0, ""),
            ("val_min", 1.0, ""),
            ("threshold", 1.0, ""),
        ):
            value = getattr(self, name)
            if not _is_number(value) or not 0.0 <= value <= high:
                raise LatentnnError(
                    f"detector {name} must be in [0, {high:g}]{unit}, got {value!r}"
                )
        return self


def _is_number(x: object) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


#: the paper's real-robot detectors (its "Real robot" section)
PRESETS: dict[str, DetectorConfig] = {
    # goal patch: more than 25% blue pixels anywhere in the wrist camera
    "blue_patch": DetectorConfig(
        camera=WRIST_CAMERA,
        region=(0.0, 1.0, 0.0, 1.0),
        hue_low=190.0,
        hue_high=260.0,
        sat_min=0.4,
        val_min=0.2,
        threshold=0.25,
    ),
    # block reaching: more than 65% red pixels in the bottom half of the wrist camera
    "red_block": DetectorConfig(
        camera=WRIST_CAMERA,
        region=(0.5, 1.0, 0.0, 1.0),
        hue_low=340.0,
        hue_high=20.0,
        sat_min=0.4,
        val_min=0.2,
        threshold=0.65,
    ),
}


def preset(name: str, **overrides: object) -> DetectorConfig:
    """The named preset with ``overrides`` applied (e.g. ``threshold=0.1``), validated."""
    if name not in PRESETS:
        raise LatentnnError(f"unknown detector preset {name!r}: choose one of {', '.join(PRESETS)}")
    try:
        cfg = dataclasses.replace(PRESETS[name], **overrides)
    except TypeError as exc:
        raise LatentnnError(f"bad override for detector preset {name!r}: {exc}") from exc
    return cfg.validate()


def camera_image(image: np.ndarray, camera: int) -> np.ndarray:
    """One uint8 ``[H, W, 3]`` image: ``camera`` of an observation uint8 ``[6, H, W]``,
    or ``image`` itself when it already is ``[H, W, 3]``."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise LatentnnError(f"detector needs a uint8 image, got {image.dtype}")
    if image.ndim == 3 and image.shape[0] == 3 * NUM_CAMERAS:
        return image[3 * camera : 3 * camera + 3].transpose(1, 2, 0)
    if image.ndim == 3 and image.shape[2] == 3:
        return image
    raise LatentnnError(
        f"detector needs an observation uint8 [6, H, W] or an image uint8 [H, W, 3], "
        f"got shape {list(image.shape)}"
    )


def colour_mask(rgb: np.ndarray, cfg: DetectorConfig) -> np.ndarray:
    """bool ``[H, W]``: pixels of uint8 ``[H, W, 3]`` ``rgb`` inside ``cfg``'s HSV range."""
    hsv = rgb_to_hsv(rgb.astype(np.float64) / 255.0)
    hue = hsv[..., 0] * 360.0
    if cfg.hue_low <= cfg.hue_high:
        in_hue = (hue >= cfg.hue_low) & (hue <= cfg.hue_high)
    else:  # wraps through 0 degrees
        in_hue = (hue >= cfg.hue_low) | (hue <= cfg.hue_high)
    return in_hue & (hsv[..., 1] >= cfg.sat_min) & (hsv[..., 2] >= cfg.val_min)


def region_slices(height: int, width: int, region: tuple[float, ...]) -> tuple[slice, slice]:
    """Row and column slices of the fractional ``region`` (at least one pixel each)."""
    top, bottom, left, right = region
    r0, c0 = int(round(top * height)), int(round(left * width))
    r1 = max(int(round(bottom * height)), r0 + 1)
    c1 = max(int(round(right * width)), c0 + 1)
    return slice(min(r0, height - 1), r1), slice(min(c0, width - 1), c1)


def colour_fraction(image: np.ndarray, cfg: DetectorConfig) -> float:
    """Fraction in [0, 1] of ``cfg.region``'s pixels whose colour is in ``cfg``'s range."""
    rgb = camera_image(image, cfg.camera)
    rows, cols = region_slices(rgb.shape[0], rgb.shape[1], cfg.region)
    return float(colour_mask(rgb[rows, cols], cfg).mean())


def detect(image: np.ndarray, cfg: DetectorConfig) -> tuple[bool, float]:
    """``(success, fraction)`` for an observation uint8 ``[6, H, W]`` or an image
    uint8 ``[H, W, 3]``: success when the fraction is strictly above ``cfg.threshold``."""
    cfg.validate()
    fraction = colour_fraction(image, cfg)
    return fraction > cfg.threshold, fraction


class PixelSuccessDetector:
    """``detector(obs) -> (success, fraction)`` for a fixed, validated config."""

    def __init__(self, cfg: DetectorConfig | str) -> None:
        self.cfg = preset(cfg) if isinstance(cfg, str) else cfg.validate()

    def __call__(self, image: np.ndarray) -> tuple[bool, float]:
        # validated once, at construction: nothing to check per env step
        fraction = colour_fraction(image, self.cfg)
        return fraction > self.cfg.threshold, fraction


def load_frames(path: str) -> np.ndarray:
    """A PNG/JPEG as the detector's input: two cameras side by side (``teleop --preview``,
    ``env.render()``: uint8 [H, 2H, 3]) become an observation uint8 [6, H, H]; any other
    image stays one uint8 [H, W, 3] camera."""
    import imageio.v3 as iio

    try:
        img = np.asarray(iio.imread(path))
    except (OSError, ValueError) as exc:
        raise LatentnnError(f"cannot read image {path}: {exc}") from exc
    img = img[..., :3] if img.ndim == 3 else np.repeat(img[..., None], 3, axis=2)
    h, w = img.shape[:2]
    if w == 2 * h:
        return np.concatenate([img[:, :h], img[:, h:]], axis=2).transpose(2, 0, 1).copy()
    return img.astype(np.uint8)


def calibrate(paths: list[str], cfg: DetectorConfig) -> Iterator[tuple[str, float, bool]]:
    """Yields (path, fraction, success) per image: to place a threshold between the
    fractions of success frames and of failure frames."""
    cfg.validate()
    for p in paths:
        success, fraction = detect(load_frames(p), cfg)
        yield p, fraction, success
