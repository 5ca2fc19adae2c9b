import numpy as np
import pytest

from sonoptic import FrameValidationError, SonarFrame


def make(n_r=5, n_b=4, **kw):
    args = dict(intensity=np.zeros((n_r, n_b), np.uint8),
                bearings_rad=np.linspace(-0.3, 0.3, n_b), ranges_m=np.linspace(1, 2, n_r))
    args.update(kw)
    return SonarFrame(**args)


def test_valid_frame_properties():
    f = make(bearings_rad=[0.2, 0.1, -0.05, -0.3], ranges_m=[0.5, 0.6, 0.8, 1.3, 2.0],
             timestamp_ns=1371198079122519000, sound_speed_mps=1500, frequency_hz=2.25e6)
    assert f.shape == (5, 4) and f.n_beams == 4 and f.n_ranges == 5
    assert f.range_min_m == 0.5 and f.range_max_m == 2.0
    assert f.bearing_min_rad == -0.3 and f.bearing_max_rad == 0.2
    assert f.timestamp_ns == 1371198079122519000
    s = f.summary()
    assert s["bearing_max_deg"] == pytest.approx(np.degrees(0.2))
    assert f.equals(f.replace()) and not f.equals(f.replace(timestamp_ns=1))


@pytest.mark.parametrize(
    "kw, msg",
    [
        (dict(bearings_rad=[0.1, 0.1, 0.2, 0.3]), "strictly monotonic"),
        (dict(bearings_rad=[0.1, 0.2, 0.15, 0.3]), "strictly monotonic"),
        (dict(bearings_rad=[0.1, 0.2, 0.3]), r"shape \(4,\)"),
        (dict(ranges_m=[1, 2, 2, 3, 4]), "strictly increasing"),
        (dict(ranges_m=[-1, 2, 3, 4, 5]), ">= 0"),
        (dict(ranges_m=[1, 2, np.nan, 4, 5]), "finite"),
        (dict(intensity=np.full((5, 4), np.nan, np.float32)), "finite"),
        (dict(intensity=np.zeros((5, 4), np.complex64)), "dtype"),
        (dict(intensity=np.zeros((5, 4, 2), np.uint8)), "2-D"),
        (dict(sound_speed_mps=-3.0), "sound_speed_mps"),
        (dict(beam_widths_rad=[0.1, 0.1]), "beam_widths_rad"),
        (dict(bearings_rad=[-4.0, 0.1, 0.2, 0.3]), r"\(-pi, pi\)"),
    ],
)
def test_invalid_frames_name_the_problem(kw, msg):
    with pytest.raises(FrameValidationError, match=msg):
        make(**kw)


def test_with_intensity_keeps_geometry():
    f = make()
    g = f.with_intensity(np.ones((5, 4), np.float32))
    assert g.same_geometry(f) and g.intensity.dtype == np.float32
    with pytest.raises(FrameValidationError, match="shape"):
        f.with_intensity(np.ones((4, 5)))
