"""Hypothesis strategies shared by the tests."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from sonoptic.sonar.frame import SUPPORTED_DTYPES, SonarFrame


@st.composite
def sonar_frames(draw: st.DrawFn, *, shape: tuple[int, int] | None = None,
                 dtype: np.dtype | None = None, float32_fields: bool = False) -> SonarFrame:
    """Random valid frames: any dtype, uneven tables, bearings either way round.

    With ``float32_fields`` every float field is float32-representable, scalars that a
    ROS message stores as 0-for-None are > 0, the stamp fits ``builtin_interfaces/Time``
    and there is no metadata: what survives a ``ProjectedSonarImage`` exactly.
    """
    width = 32 if float32_fields else 64
    n_ranges, n_beams = shape or (draw(st.integers(1, 9)), draw(st.integers(1, 7)))
    dt = dtype if dtype is not None else draw(st.sampled_from(SUPPORTED_DTYPES))
    elements = (st.floats(allow_nan=False, allow_infinity=False, width=dt.itemsize * 8)
                if dt.kind == "f" else None)
    intensity = draw(hnp.arrays(dt, (n_ranges, n_beams), elements=elements))
    bearings = sorted(draw(st.lists(st.floats(-3.1, 3.1), min_size=n_beams, max_size=n_beams,
                                    unique=True)))
    if draw(st.booleans()):
        bearings = bearings[::-1]
    ranges = sorted(draw(st.lists(st.floats(0, 1e4, width=width), min_size=n_ranges,
                                  max_size=n_ranges, unique=True)))
    scalar = st.none() | st.floats(0.5 if float32_fields else 0, 1e7, width=width)
    widths = draw(st.none() | st.floats(0, 0.5, width=width)
                  | st.lists(st.floats(0, 0.5, width=width), min_size=n_beams,
                             max_size=n_beams))
    stamps = (st.integers(0, 2**31 * 10**9 - 1) if float32_fields
              else st.integers(-(2**63), 2**63 - 1))
    metadata = (st.just({}) if float32_fields else
                st.dictionaries(st.text(max_size=5), st.integers() | st.text(max_size=5),
                                max_size=3))
    return SonarFrame(
        intensity=intensity, bearings_rad=bearings, ranges_m=ranges,
        timestamp_ns=draw(stamps), sound_speed_mps=draw(scalar), frequency_hz=draw(scalar),
        beam_widths_rad=widths, vertical_aperture_rad=draw(st.none() | st.floats(0, 3,
                                                                                 width=width)),
        metadata=draw(metadata),
    )
