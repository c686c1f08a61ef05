"""Pixel success detectors: colour fractions of synthetic images and a rendered Lift frame."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from latentnn.errors import LatentnnError
from latentnn.robot.detectors import (
    PRESETS,
    DetectorConfig,
    PixelSuccessDetector,
    colour_fraction,
    detect,
    preset,
)

SIZE = 20  # 400 pixels: one pixel is 0.25% of the image
BLUE = (30, 60, 220)  # hue ~231 degrees
RED_BELOW_ZERO = (230, 20, 50)  # hue ~351 degrees
RED_ABOVE_ZERO = (230, 50, 20)  # hue ~9 degrees
ORANGE = (230, 140, 20)  # hue ~34 degrees, outside red's 340..20
WHITE, GREY, DARK_RED = (245, 245, 245), (128, 128, 128), (30, 2, 4)


def image_with(colour: tuple[int, int, int], num_pixels: int, background=WHITE) -> np.ndarray:
    """uint8 [SIZE, SIZE, 3]: the first ``num_pixels`` pixels (row-major) in ``colour``."""
    img = np.empty((SIZE * SIZE, 3), dtype=np.uint8)
    img[:] = background
    img[:num_pixels] = colour
    return img.reshape(SIZE, SIZE, 3)


def as_observation(camera0: np.ndarray, camera1: np.ndarray) -> np.ndarray:
    """uint8 [6, H, W] from two uint8 [H, W, 3] images."""
    return np.concatenate([camera0, camera1], axis=2).transpose(2, 0, 1).copy()


def test_blue_patch_threshold_is_strict_at_25_percent():
    cfg = PRESETS["blue_patch"]
    at = image_with(BLUE, 100)  # exactly 25%
    above = image_with(BLUE, 101)
    below = image_with(BLUE, 99)
    assert detect(at, cfg) == (False, 0.25)
    assert detect(above, cfg) == (True, 101 / 400)
    assert detect(below, cfg) == (False, 99 / 400)


def test_observation_reads_the_configured_camera():
    blue, white = image_with(BLUE, 200), image_with(BLUE, 0)
    obs = as_observation(white, blue)  # blue only in camera 1 (the wrist camera)
    assert detect(obs, PRESETS["blue_patch"]) == (True, 0.5)
    front = dataclasses.replace(PRESETS["blue_patch"], camera=0)
    assert detect(obs, front) == (False, 0.0)
    # the same images swapped: camera 0 sees blue
    assert colour_fraction(as_observation(blue, white), front) == 0.5


def test_red_hue_range_wraps_through_zero():
    cfg = dataclasses.replace(PRESETS["red_block"], region=(0.0, 1.0, 0.0, 1.0))
    assert colour_fraction(image_with(RED_BELOW_ZERO, 40), cfg) == 0.1
    assert colour_fraction(image_with(RED_ABOVE_ZERO, 40), cfg) == 0.1
    assert colour_fraction(image_with(ORANGE, 40), cfg) == 0.0
    assert colour_fraction(image_with(BLUE, 40), cfg) == 0.0
    # greys and near-black reds fail the saturation / value floors
    assert colour_fraction(image_with(GREY, 400), cfg) == 0.0
    assert colour_fraction(image_with(DARK_RED, 400), cfg) == 0.0
    # a range that does not wrap (0..20) no longer counts hue ~351
    no_wrap = dataclasses.replace(cfg, hue_low=0.0)
    assert colour_fraction(image_with(RED_BELOW_ZERO, 40), no_wrap) == 0.0
    assert colour_fraction(image_with(RED_ABOVE_ZERO, 40), no_wrap) == 0.1


def test_red_block_counts_only_the_bottom_half():
    cfg = PRESETS["red_block"]
    assert cfg.region == (0.5, 1.0, 0.0, 1.0) and cfg.threshold == 0.65
    img = image_with(WHITE, 0)
    img[SIZE // 2 :, :14] = RED_BELOW_ZERO  # 14 of 20 columns of the bottom half: 70%
    assert detect(img, cfg) == (True, 0.7)
    whole = dataclasses.replace(cfg, region=(0.0, 1.0, 0.0, 1.0))
    assert detect(img, whole) == (False, 0.35)
    # red in the top half only is invisible to the bottom-half detector
    assert detect(img[::-1].copy(), cfg) == (False, 0.0)
    # 13 columns: 65% is not strictly above the threshold
    img[SIZE // 2 :, 13] = WHITE
    assert detect(img, cfg) == (False, 0.65)


def test_left_right_region_bounds():
    img = image_with(WHITE, 0)
    img[:, : SIZE // 4] = BLUE  # the left quarter
    left = dataclasses.replace(PRESETS["blue_patch"], region=(0.0, 1.0, 0.0, 0.25))
    right = dataclasses.replace(PRESETS["blue_patch"], region=(0.0, 1.0, 0.25, 1.0))
    assert colour_fraction(img, left) == 1.0 and colour_fraction(img, right) == 0.0


def test_preset_overrides_and_detector_object():
    cfg = preset("red_block", threshold=0.1)
    assert cfg.threshold == 0.1 and cfg.hue_low == PRESETS["red_block"].hue_low
    detector = PixelSuccessDetector("blue_patch")
    assert detector(image_with(BLUE, 120)) == (True, 0.3)
    assert PixelSuccessDetector(cfg)(image_with(RED_ABOVE_ZERO, 0)) == (False, 0.0)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"region": (0.6, 0.4, 0.0, 1.0)}, r"0 <= top < bottom <= 1"),
        ({"region": (0.0, 1.0, 0.5, 0.5)}, r"0 <= left < right <= 1"),
        ({"region": (0.0, 1.2, 0.0, 1.0)}, r"region"),
        ({"region": (0.0, 1.0)}, r"four numbers"),
        ({"camera": 2}, r"camera must be 0 or 1"),
        ({"camera": -1}, r"camera must be 0 or 1"),
        ({"camera": True}, r"camera must be 0 or 1"),
        ({"threshold": 1.5}, r"threshold must be in \[0, 1\]"),
        ({"threshold": -0.1}, r"threshold must be in \[0, 1\]"),
        ({"threshold": float("nan")}, r"threshold must be in \[0, 1\]"),
        ({"hue_low": 400.0}, r"hue_low must be in \[0, 360\] degrees"),
        ({"sat_min": 2.0}, r"sat_min must be in \[0, 1\]"),
    ],
)
def test_bad_configs_are_rejected_with_one_line(overrides, message):
    bad = dataclasses.replace(DetectorConfig(), **overrides)
    with pytest.raises(LatentnnError, match=message) as info:
        detect(image_with(BLUE, 10), bad)
    assert "\n" not in str(info.value)
    with pytest.raises(LatentnnError, match=message):
        PixelSuccessDetector(bad)


def test_bad_inputs_are_rejected():
    with pytest.raises(LatentnnError, match="unknown detector preset 'green'"):
        preset("green")
    with pytest.raises(LatentnnError, match="bad override"):
        preset("red_block", colour="red")
    with pytest.raises(LatentnnError, match=r"got shape \[4, 20, 20\]"):
        detect(np.zeros((4, SIZE, SIZE), np.uint8), PRESETS["blue_patch"])
    with pytest.raises(LatentnnError, match="uint8"):
        detect(np.zeros((SIZE, SIZE, 3), np.float32), PRESETS["blue_patch"])


@pytest.mark.robosuite
def test_lift_cube_fills_the_wrist_camera_when_the_gripper_is_over_it():
    try:
        from latentnn.envs import make_env, robosuite_tasks  # noqa: F401
    except LatentnnError as exc:
        pytest.skip(f"robosuite tasks unavailable: {exc}")
    env = make_env("lift", image_size=64, seed=0)
    try:
        obs, info = env.reset(seed=0)
        red = PRESETS["red_block"]  # wrist camera, bottom half, hue 340..20
        at_reset = colour_fraction(obs, red)
        # proportional steps that put the open gripper 3 cm above the cube's centre
        for _ in range(12):
            gt = info["gt"]
            action = np.zeros(7, np.float32)
            action[:3] = np.clip(25.0 * (gt["cube_pos"] + [0, 0, 0.03] - gt["eef_pos"]), -1, 1)
            action[6] = -1.0
            obs, _, _, _, info = env.step(action)
        offset = info["gt"]["eef_pos"] - info["gt"]["cube_pos"]
        over_cube = colour_fraction(obs, red)
    finally:
        env.close()
    assert np.allclose(offset, [0, 0, 0.03], atol=0.01)
    # measured (64 px, seed 0): 0.0 at reset (the cube is in the top half), ~0.08 above it
    assert at_reset < 0.01
    assert over_cube > 0.05 and over_cube > at_reset + 0.05
    # the sim's wrist camera sits behind the fingers, so the cube never fills 65% of the
    # bottom half as the paper's real block does: a sim detector needs its own threshold
    assert not detect(obs, red)[0]
    sim = dataclasses.replace(red, threshold=0.04)
    assert detect(obs, sim)[0]
