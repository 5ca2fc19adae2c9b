import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sonoptic import SonarFrame
from sonoptic.sonar.fan import COLORMAPS, clear_cache, fan_geometry, fan_image, render


def uneven_bearings(n, half_fov_deg=60.0):
    # equal steps in sin(theta): denser in the middle, like many arrays
    s = np.linspace(-np.sin(np.radians(half_fov_deg)), np.sin(np.radians(half_fov_deg)), n)
    return np.arcsin(s)


def test_geometry_size_and_cache():
    b, r = np.radians(np.linspace(-65, 65, 768)), np.linspace(0.0, 50, 1500)
    g = fan_geometry(b, r, height=1000)
    h, w = g.shape
    assert h == 1000 and 1780 <= w <= 1840
    assert fan_geometry(b, r, height=1000) is g  # cached
    assert fan_geometry(b, r * 1.01, height=1000) is not g  # new geometry, new maps
    g2 = fan_geometry(b, r, metres_per_pixel=0.1)
    assert g2.metres_per_pixel == 0.1 and g2.shape[0] == pytest.approx(501, abs=1)
    clear_cache()
    assert fan_geometry(b, r, height=1000) is not g


@settings(max_examples=150, deadline=None)
@given(u=st.floats(0, 599), v=st.floats(0, 399))
def test_pixel_polar_pixel_round_trip(u, v):
    g = fan_geometry(uneven_bearings(64), np.geomspace(1.0, 9.0, 50), height=400)
    b, r, inside = g.pixel_to_polar(u, v)
    u2, v2 = g.polar_to_pixel(b, r)
    assert abs(u2 - u) < 1e-6 and abs(v2 - v) < 1e-6
    if inside:
        assert g.bearing_edges_rad[0] <= b <= g.bearing_edges_rad[1]
        assert g.range_edges_m[0] <= r <= g.range_edges_m[1]


@settings(max_examples=100, deadline=None)
@given(b=st.floats(-3.0, 3.0), r=st.floats(0.0, 30.0))
def test_points_outside_the_fan_are_reported(b, r):
    bearings = uneven_bearings(32, 40.0)
    ranges = np.linspace(2.0, 10.0, 81)  # spacing 0.1 -> extent [1.95, 10.05]
    g = fan_geometry(bearings, ranges, height=300)
    inside = bool(g.contains_polar(b, r))
    half = (bearings[1] - bearings[0]) / 2
    expect = (bearings[0] - half <= b <= bearings[-1] + half) and (1.95 <= r <= 10.05)
    assert inside == expect
    # The rendered maps agree (an all-bright frame lights exactly the fan): a pixel
    # whose centre is outside the extent is dark, one inside is lit. This checks the
    # remap maps, not contains_polar against itself.
    u, v = g.polar_to_pixel(b, r)
    ui, vi = int(round(float(u))), int(round(float(v)))
    if 0 <= vi < g.shape[0] and 0 <= ui < g.shape[1]:
        lit = _all_bright_fan(g)[vi, ui] > 0
        _, _, centre_inside = g.pixel_to_polar(ui, vi)
        assert lit == bool(centre_inside)
        assert g.mask[vi, ui] == lit


_BRIGHT: dict[int, np.ndarray] = {}


def _all_bright_fan(g):
    key = id(g)
    if key not in _BRIGHT:
        data = np.full((g.ranges_m.size, g.bearings_rad.size), 255, np.uint8)
        _BRIGHT[key] = g.warp(data, interpolation="nearest")
    return _BRIGHT[key]


@pytest.mark.parametrize("flip", [False, True])
def test_targets_land_at_their_true_bearing_and_range(flip):
    """Bright cells on an uneven table with a non-zero minimum range render in place."""
    bearings = uneven_bearings(96, 60.0)
    ranges = 3.0 + np.cumsum(np.linspace(0.02, 0.06, 200))  # uneven, starts at ~3 m
    data = np.zeros((200, 96), np.uint8)
    targets = [(10, 5), (100, 48), (180, 90), (0, 0), (199, 95)]
    for i, j in targets:
        data[i, j] = 255
    if flip:  # same scene stored right-to-left (as ARIS does): identical picture
        data, bearings = data[:, ::-1].copy(), bearings[::-1].copy()
        targets = [(i, 95 - j) for i, j in targets]
    frame = SonarFrame(data, bearings, ranges)
    fan = fan_image(frame, height=800, interpolation="nearest")
    g = fan_geometry(bearings, ranges, height=800)
    for i, j in targets:
        u, v = g.polar_to_pixel(bearings[j], ranges[i])
        assert fan[int(round(float(v))), int(round(float(u)))] == 255, (i, j)
    # every lit pixel maps back to a lit cell's neighbourhood (nearest sampling)
    vs, us = np.nonzero(fan)
    b, r, inside = g.pixel_to_polar(us, vs)
    assert inside.all()
    beam, row = g.polar_to_index(b, r)
    lit = {(i, j) for i, j in targets}
    assert all((int(round(rw)), int(round(bm))) in lit for rw, bm in zip(row, beam, strict=True))


def test_uniform_assumption_would_misplace_targets():
    """Regression guard for the 'linspace bearings' pitfall: the table is honoured."""
    bearings = uneven_bearings(64, 60.0)
    ranges = np.linspace(1, 10, 100)
    g = fan_geometry(bearings, ranges, height=400)
    j = 12
    beam, _ = g.polar_to_index(bearings[j], 5.0)
    assert beam == pytest.approx(j, abs=1e-9)
    lin = np.linspace(bearings[0], bearings[-1], 64)
    assert abs(lin[j] - bearings[j]) > np.radians(1.0)


def test_bilinear_interpolates_between_beams_and_outside_is_zero():
    bearings = np.radians([-10.0, 0.0, 10.0])
    ranges = np.array([5.0, 6.0])
    data = np.array([[0, 100, 200], [0, 100, 200]], np.float32)
    g = fan_geometry(bearings, ranges, height=200)
    fan = g.warp(data)
    u, v = g.polar_to_pixel(np.radians(5.0), 5.5)
    # half way between beams 1 and 2 in bearing -> ~150 (pixel quantisation allowed)
    assert fan[int(round(float(v))), int(round(float(u)))] == pytest.approx(150, abs=4)
    assert np.all(fan[~g.mask] == 0)
    assert fan.dtype == np.float32


@pytest.mark.parametrize("cmap", sorted(COLORMAPS))
def test_render_colormaps_and_overlay(cmap):
    rng = np.random.default_rng(1)
    f = SonarFrame(rng.integers(0, 255, (120, 40), dtype=np.uint8), uneven_bearings(40, 45),
                   np.linspace(0.5, 12, 120))
    img = render(f, height=240, colormap=cmap, rings=True, bearing_lines=True)
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[0] == 240
    plain = render(f, height=240, colormap=cmap)
    g = fan_geometry(f.bearings_rad, f.ranges_m, height=240)
    assert np.all(plain[~g.mask] == 0)
    assert (img != plain).any()  # the overlay drew something


def test_render_rejects_unknown_colormap():
    f = SonarFrame(np.zeros((4, 3), np.uint8), [-0.1, 0, 0.1], [1, 2, 3, 4])
    with pytest.raises(ValueError, match="unknown colormap 'nope'"):
        render(f, colormap="nope")


def test_uint16_scaled_by_full_range_not_127():
    f = SonarFrame(np.full((4, 3), 65535, np.uint16), [-0.1, 0, 0.1], [1, 2, 3, 4])
    img = render(f, height=50)
    g = fan_geometry(f.bearings_rad, f.ranges_m, height=50)
    assert img[g.mask].min() == 255


def test_fan_area_matches_the_annular_sector():
    """Independent of the mask code: lit pixels of a uniform frame cover the sector's area."""
    bearings = np.radians(np.linspace(-40, 40, 81))  # 1 deg spacing -> edges +-40.5 deg
    ranges = np.linspace(2.0, 10.0, 161)  # 0.05 m spacing -> edges 1.975 .. 10.025 m
    f = SonarFrame(np.full((161, 81), 255, np.uint8), bearings, ranges)
    g = fan_geometry(bearings, ranges, height=900)
    lit = np.count_nonzero(fan_image(f, height=900, interpolation="nearest"))
    area = np.radians(81.0) / 2 * (10.025**2 - 1.975**2)
    assert lit * g.metres_per_pixel**2 == pytest.approx(area, rel=0.01)


def test_size_limits_and_bad_overlay_steps():
    from sonoptic.sonar.fan import draw_overlay

    b, r = np.radians(np.linspace(-65, 65, 64)), np.linspace(0.5, 50, 100)
    with pytest.raises(ValueError, match="limit is 20000 px a side"):
        fan_geometry(b, r, height=20000)  # 20000 tall is ~36000 wide
    with pytest.raises(ValueError, match="Mpx"):
        fan_geometry(b, r, metres_per_pixel=0.004)
    with pytest.raises(ValueError, match="40000 range bins"):
        fan_geometry(b, np.linspace(1, 40, 40000), height=100)
    g = fan_geometry(b, r, height=200)
    img = np.zeros(g.shape + (3,), np.uint8)
    with pytest.raises(ValueError, match="ring_step_m must be a finite number > 0, got -1.0"):
        draw_overlay(img, g, ring_step_m=-1.0)
    with pytest.raises(ValueError, match="bearing_step_deg"):
        draw_overlay(img, g, bearing_step_deg=float("nan"))
    draw_overlay(img, g, ring_step_m=1e-9, bearing_step_deg=1e-9)  # bounded, returns
    assert img.any()


def test_cache_shares_maps_for_negligibly_different_tables():
    b = np.radians(np.linspace(-7.3, 7.3, 48))
    r = 3.3 + 0.01005 * np.arange(2000)
    g = fan_geometry(b, r, height=300)
    # a sound-speed drift of 0.1 mm/s scales ranges by ~7e-8: same maps
    assert fan_geometry(b, r * (1 + 7e-8), height=300) is g
    assert fan_geometry(b, r * 1.001, height=300) is not g


@pytest.mark.parametrize("dtype", [np.int32, np.uint32, np.int64, np.float32, np.float64])
def test_wide_and_float_dtypes_are_auto_ranged(dtype):
    rng = np.random.default_rng(3)
    data = rng.integers(0, 200, (60, 30)).astype(dtype)
    f = SonarFrame(data, np.radians(np.linspace(-20, 20, 30)), np.linspace(1, 5, 60))
    img = render(f, height=200)
    g = fan_geometry(f.bearings_rad, f.ranges_m, height=200)
    inside = img[g.mask][:, 0].astype(float)
    assert 60 < inside.mean() < 200 and inside.std() > 30
    # explicit full range shows small values near black
    assert render(f, height=200, auto_range=False, vmin=0, vmax=1e6)[g.mask].max() < 5


def test_aris_beam_zero_is_drawn_on_the_right(shared_data):
    from sonoptic.io import open_sonar

    with open_sonar(shared_data / "sonar/aris/sample.aris") as src:
        frame = src[0]
    data = np.zeros(frame.shape, np.uint8)
    data[:, 0] = 255  # beam 0: the right-most beam of an ARIS
    fan = fan_image(frame.with_intensity(data), height=400, interpolation="nearest")
    vs, us = np.nonzero(fan)
    assert us.size and us.min() > fan.shape[1] / 2


def test_overlay_label_scale_and_outline():
    from sonoptic.sonar.fan import draw_overlay

    b, r = np.radians(np.linspace(-65, 65, 64)), np.linspace(0.5, 50, 100)
    g = fan_geometry(b, r, height=400)
    white = (255, 255, 255)
    lines = draw_overlay(np.zeros(g.shape + (3,), np.uint8), g, color=white, labels=False)
    small = draw_overlay(np.zeros(g.shape + (3,), np.uint8), g, color=white)
    big = draw_overlay(np.zeros(g.shape + (3,), np.uint8), g, color=white, label_scale=3.0)
    ink = [int((im > 0).any(axis=2).sum()) for im in (lines, small, big)]
    # the labels' ink grows with the scale (about its square); the lines stay the same
    assert ink[2] - ink[0] > 4 * (ink[1] - ink[0]) > 0
    # outline: a dark halo around the labels, lines unchanged
    halo = np.full(g.shape + (3,), 128, np.uint8)
    draw_overlay(halo, g, color=white, label_scale=2.0, label_outline=(0, 0, 0))
    assert (halo == 0).all(axis=2).sum() > 0
    plain = np.full(g.shape + (3,), 128, np.uint8)
    draw_overlay(plain, g, color=white, label_scale=2.0)
    assert (plain == 0).all(axis=2).sum() == 0
    for bad in (0.0, -1.0, float("inf"), 50.0):
        with pytest.raises(ValueError, match="label_scale must be a number in"):
            draw_overlay(np.zeros(g.shape + (3,), np.uint8), g, label_scale=bad)
