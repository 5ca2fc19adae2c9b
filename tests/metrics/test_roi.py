"""cnr() (Eq. 11) and iou() (Eq. 12)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from sonoptic.metrics import cnr, iou, roi_mask
from sonoptic.sonar.frame import SonarFrame


def _frame(intensity: np.ndarray) -> SonarFrame:
    n_r, n_b = intensity.shape
    return SonarFrame(
        intensity=intensity,
        bearings_rad=np.linspace(-0.5, 0.5, n_b),
        ranges_m=np.linspace(0.5, 10.0, n_r),
        timestamp_ns=0,
        sound_speed_mps=1500.0,
    )


def test_cnr_formula_with_rectangles() -> None:
    rng = np.random.default_rng(3)
    img = rng.normal(10.0, 2.0, (50, 40))
    img[10:20, 10:20] += 8.0
    t = img[10:20, 10:20]
    b = img[30:50, 0:40]
    expected = abs(t.mean() - b.mean()) / b.std()
    assert cnr(img, (10, 10, 20, 20), (30, 0, 50, 40)) == pytest.approx(expected, rel=1e-12)


def test_cnr_masks_equal_rectangles() -> None:
    rng = np.random.default_rng(4)
    img = rng.integers(0, 255, (30, 30)).astype(np.uint8)
    tm = roi_mask((2, 3, 12, 13), (30, 30))
    bm = roi_mask((15, 0, 30, 30), (30, 30))
    assert tm.sum() == 100 and bm.sum() == 450
    assert cnr(img, tm, bm) == cnr(img, (2, 3, 12, 13), (15, 0, 30, 30))


def test_cnr_on_sonar_frame_uses_intensity() -> None:
    rng = np.random.default_rng(5)
    data = rng.random((64, 32)).astype(np.float32)
    data[5:15, 5:10] += 3
    frame = _frame(data)
    assert cnr(frame, (5, 5, 15, 10), (40, 0, 64, 32)) == pytest.approx(
        cnr(data, (5, 5, 15, 10), (40, 0, 64, 32))
    )


def test_cnr_is_scale_and_offset_free() -> None:
    rng = np.random.default_rng(6)
    img = rng.random((20, 20))
    img[:5, :5] += 1
    a = cnr(img, (0, 0, 5, 5), (10, 10, 20, 20))
    assert cnr(img * 255 + 7, (0, 0, 5, 5), (10, 10, 20, 20)) == pytest.approx(a)


def test_cnr_article_example_shape() -> None:
    # enhancement (median + gamma) raising CNR is what the article reports; the value
    # itself: target mean 4, background alternating 0/1
    img = np.zeros((10, 10))
    img[:, 5:] = 4.0
    img[0::2, :5] += 1.0
    assert cnr(img, (0, 5, 10, 10), (0, 0, 10, 5)) == pytest.approx(7.0)


def test_cnr_errors_name_the_roi() -> None:
    img = np.zeros((10, 10))
    img[0, 0] = 1
    with pytest.raises(ValueError, match="background_roi has zero standard deviation"):
        cnr(img, (0, 0, 2, 2), (5, 5, 10, 10))
    with pytest.raises(ValueError, match="target_roi rectangle"):
        cnr(img, (0, 0, 0, 2), (0, 0, 10, 10))
    with pytest.raises(ValueError, match="background_roi rectangle"):
        cnr(img, (0, 0, 2, 2), (5, 5, 11, 10))
    with pytest.raises(ValueError, match="background_roi mask has shape"):
        cnr(img, (0, 0, 2, 2), np.ones((9, 10), bool))
    with pytest.raises(ValueError, match="selects no pixel"):
        cnr(img, np.zeros((10, 10), bool), (0, 0, 10, 10))
    with pytest.raises(ValueError, match="boolean mask"):
        cnr(img, np.ones((10, 10), np.uint8), (0, 0, 10, 10))
    with pytest.raises(ValueError, match="must be 2-D"):
        cnr(np.zeros((10, 10, 3)), (0, 0, 2, 2), (0, 0, 10, 10))
    nan = img.copy()
    nan[1, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        cnr(nan, (0, 0, 2, 2), (0, 0, 10, 10))


def test_iou_basic() -> None:
    a = np.zeros((4, 4), bool)
    a[:2] = True
    b = np.zeros((4, 4), bool)
    b[1:3] = True
    assert iou(a, b) == pytest.approx(1 / 3)
    assert iou(a, a) == 1.0
    assert iou(a, ~a) == 0.0


def test_iou_empty_masks_and_errors() -> None:
    z = np.zeros((3, 3), bool)
    assert iou(z, z) == 1.0
    with pytest.raises(ValueError, match="shape"):
        iou(z, np.zeros((3, 4), bool))
    with pytest.raises(ValueError, match="mask_b must be a boolean mask"):
        iou(z, np.zeros((3, 3), np.uint8))


@settings(max_examples=100, deadline=None)
@given(
    arrays(bool, (6, 7)),
    arrays(bool, (6, 7)),
)
def test_iou_properties(a: np.ndarray, b: np.ndarray) -> None:
    v = iou(a, b)
    assert 0.0 <= v <= 1.0
    assert v == iou(b, a)
    if a.any() or b.any():
        assert v == pytest.approx((a & b).sum() / (a | b).sum())


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 8), st.integers(0, 8), st.integers(1, 4), st.integers(1, 4))
def test_shifted_rectangles_iou(r0: int, c0: int, dr: int, dc: int) -> None:
    shape = (20, 20)
    a = roi_mask((r0, c0, r0 + 6, c0 + 6), shape)
    b = roi_mask((r0 + dr, c0 + dc, r0 + dr + 6, c0 + dc + 6), shape)
    inter = max(0, 6 - dr) * max(0, 6 - dc)
    assert iou(a, b) == pytest.approx(inter / (72 - inter))
