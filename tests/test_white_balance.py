"""White balance from a frame's most neutral pixels (calibration.white_balance)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calibration.errors import CalibrationError
from calibration.white_balance import apply_gains, frame_gains, gains_lut, neutral_gains


def tinted_scene(tint: tuple[float, float, float], rng: int = 0) -> np.ndarray:
    """A grey floor at two brightnesses with saturated discs over a fifth of it, tinted and noisy."""
    gen = np.random.default_rng(rng)
    img = np.full((240, 320, 3), 120.0)
    img[:, 160:] = 200.0
    paints = [(51, 51, 204), (51, 204, 51), (204, 51, 51), (51, 204, 204), (204, 51, 204), (204, 204, 51)]
    for k in range(40):
        cv2.circle(img, (int(gen.integers(10, 310)), int(gen.integers(10, 230))), 12, paints[k % 6], -1)
    img = img * np.asarray(tint)[None, None, :] + gen.normal(0, 3.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("tint", [(1.1, 1.0, 0.9), (0.9, 1.0, 1.1), (1.2, 1.0, 0.8), (1.0, 1.0, 1.0)])
def test_gains_undo_a_tint_whatever_its_direction(tint: tuple[float, float, float]) -> None:
    img = tinted_scene(tint)
    for gains in (neutral_gains(img), frame_gains(img)):
        residual = gains * np.asarray(tint)
        assert np.ptp(residual / residual.mean()) < 0.01  # the grey floor is grey again
        assert gains.mean() == pytest.approx(1.0)


def test_a_mask_restricts_the_neutral_pixels() -> None:
    img = tinted_scene((1.1, 1.0, 0.9))
    img[:, :100] = (40, 140, 60)  # a green board over a third of the frame
    mask = np.zeros(img.shape[:2], dtype=bool)
    mask[:, 200:] = True
    residual = neutral_gains(img, mask=mask) * np.array([1.1, 1.0, 0.9])
    assert np.ptp(residual / residual.mean()) < 0.01


def test_too_few_usable_pixels_give_unit_gains_and_bad_input_is_an_error() -> None:
    np.testing.assert_array_equal(neutral_gains(np.full((3, 3, 3), 255, np.uint8)), np.ones(3))
    with pytest.raises(CalibrationError, match="uint8"):
        neutral_gains(np.zeros((4, 4), np.uint8))
    with pytest.raises(CalibrationError, match="fraction"):
        neutral_gains(np.zeros((4, 4, 3), np.uint8), fraction=0.0)
    with pytest.raises(CalibrationError, match="positive"):
        gains_lut(np.array([1.0, 0.0, 1.0]))
    assert apply_gains(np.full((2, 2, 3), 200, np.uint8), np.array([1.5, 1.0, 0.5]))[0, 0].tolist() == [255, 200, 100]
