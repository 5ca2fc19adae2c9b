"""Reader for Sound Metrics ARIS ``.aris`` recordings.

An ``.aris`` file is a 1024-byte file header followed by frames; each frame is a
1024-byte frame header and ``samples_per_beam * beam_count`` bytes of uint8 samples,
stored sample-major (for every range sample, all beams in beam order). Everything is
little-endian. Both headers carry the signature ``0x05464444`` ("DDF_05"): the file
header at byte 0, the frame header at byte 12 (its field ``Version``, after
``FrameIndex`` and ``FrameTime``).

Decoding rules (Sound Metrics ARIS file SDK, ``docs/understanding-aris-data.md`` and the
C header definitions):

* The frame count is worked out from the **file size**; ``FileHeader.FrameCount`` is
  not trusted (writers do not always keep it right). A partially written last frame is
  excluded with a :class:`~sonoptic.errors.TruncatedFileWarning`; every complete frame
  stays readable.
* **Truncation or corruption.** When the file holds no complete frame, the first frame
  header's size claim (``1024 + beam_count * SamplesPerBeam``) is trusted as a truncated
  frame (warning, zero frames) only if it is plausible: ``SamplesPerBeam`` is at most
  4096, and the file header's ``NumRawBeams`` and ``SamplesPerChannel`` hints, where
  non-zero, agree with the frame's beam count and ``SamplesPerBeam``. Otherwise the
  header is taken as corrupt and :class:`~sonoptic.errors.SonarFormatError` names the
  field and its offset. With at least one complete frame a short tail is always
  treated as truncation.
* The beam count comes from ``PingMode`` (1-2: 48, 3-5: 96, 6-8: 64, 9-12: 128).
* Range: ``range_start = SampleStartDelay * 1e-6 * SoundSpeed / 2`` and
  ``sample_length = SamplePeriod * 1e-6 * SoundSpeed / 2``; sample ``k`` lies at
  ``range_start + k * sample_length`` (no half-sample offset, as in the SDK). The
  legacy ``WindowStart``/``WindowLength`` floats are kept in the metadata only.
* Beam angles come from per-lens tables selected by ``(TheSystemType, LargeLens,
  beam_count)`` (see :func:`beam_table`; the SDK's six tables are shipped). A file
  whose combination has no table still opens (its header, frame count and ranges are
  reported by :meth:`ArisFile.info`); decoding a frame then raises
  :class:`~sonoptic.errors.SonarFormatError` naming the missing table. ARIS
  numbers its beams right to left and its tables give beam 0 the most negative angle,
  so in sonoptic's convention (positive = right) ``bearings_rad = -radians(center_deg)``:
  the stored column order is kept, and the bearings *decrease* with the column index.
* ``timestamp_ns`` is ``FrameTime`` (microseconds since 1970, from the recording PC's
  clock) times 1000. The sonar's own clock (``sonarTimeStamp``) is in the metadata; do
  not mix the two.
* Sample values 0-255 stand for 0-80 dB (SDK docs); they are returned raw as uint8.
"""

from __future__ import annotations

import math
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sonoptic.errors import FrameValidationError, SonarFormatError, TruncatedFileWarning
from sonoptic.io.base import BinaryFileSource
from sonoptic.sonar.frame import SonarFrame

__all__ = [
    "ARIS_SIGNATURE",
    "ArisBeamTable",
    "ArisFile",
    "FILE_HEADER_BYTES",
    "FRAME_HEADER_BYTES",
    "beam_count_from_ping_mode",
    "beam_table",
    "nominal_frequency_hz",
    "open_aris",
]

#: Signature at the start of the file header and at byte 12 of every frame header.
ARIS_SIGNATURE = 0x05464444
_SIGNATURE_BYTES = ARIS_SIGNATURE.to_bytes(4, "little")
#: Size of the file header in bytes.
FILE_HEADER_BYTES = 1024
#: Size of each frame header in bytes.
FRAME_HEADER_BYTES = 1024

_DATA_DIR = Path(__file__).resolve().parent / "data"

# File header fields used: name -> (offset, struct code).
_FILE_FIELDS: dict[str, tuple[int, str]] = {
    "Version": (0, "I"),
    "FrameCount": (4, "I"),
    "NumRawBeams": (16, "I"),
    "SamplesPerChannel": (24, "I"),
    "Reverse": (40, "I"),
    "SN": (44, "I"),
}

# Frame header fields used: name -> (offset, struct code). FrameHeader.h offsets.
_FRAME_FIELDS: dict[str, tuple[int, str]] = {
    "FrameIndex": (0, "I"),
    "FrameTime": (4, "Q"),
    "Version": (12, "I"),
    "sonarTimeStamp": (20, "Q"),
    "WindowStart": (52, "f"),
    "WindowLength": (56, "f"),
    "ReceiverGain": (68, "I"),
    "PingMode": (436, "I"),
    "FrequencyHiLow": (440, "I"),
    "SamplePeriod": (452, "I"),
    "FrameRate": (460, "f"),
    "SoundSpeed": (464, "f"),
    "SamplesPerBeam": (468, "I"),
    "SampleStartDelay": (476, "I"),
    "LargeLens": (480, "I"),
    "TheSystemType": (484, "I"),
    "SonarSerialNumber": (488, "I"),
    "ReorderedSamples": (516, "I"),
    "Salinity": (520, "I"),
}

_SYSTEM_NAMES = {0: "ARIS 1800", 1: "ARIS 3000", 2: "ARIS 1200"}

# Nominal operating frequencies (Hz) by (TheSystemType, FrequencyHiLow), from Sound
# Metrics' model designations and product specifications: the model number is the
# high frequency in kHz (ARIS 1200: 1.2 MHz / 0.7 MHz, ARIS 1800: 1.8 / 1.1 MHz,
# ARIS 3000: 3.0 / 1.8 MHz). FrequencyHiLow = 1 is high frequency. The file does not
# record the actual centre frequency.
_NOMINAL_FREQUENCY_HZ: dict[tuple[int, int], float] = {
    (2, 1): 1.2e6,
    (2, 0): 0.7e6,
    (0, 1): 1.8e6,
    (0, 0): 1.1e6,
    (1, 1): 3.0e6,
    (1, 0): 1.8e6,
}

# Lens tables by (TheSystemType, LargeLens, beam_count) -> package data file stem. The
# numbers come from the Sound Metrics ARIS file SDK, beam-width-metrics/ (each CSV names
# its source file and commit); the pairing of tables with systems, lenses and beam counts
# follows the SDK's docs/understanding-aris-data.md table and the header files' titles.
_LENS_TABLES: dict[tuple[int, int, int], str] = {
    (0, 0, 48): "aris_beams_1800_1200_standard_48",  # BeamWidths_ARIS1800_1200_48.h
    (2, 0, 48): "aris_beams_1800_1200_standard_48",
    (0, 1, 48): "aris_beams_telephoto_48",  # BeamWidths_ARIS_Telephoto_48.h
    (2, 1, 48): "aris_beams_telephoto_48",
    (0, 0, 96): "aris_beams_1800_standard_96",  # BeamWidths_ARIS1800_96.h
    (0, 1, 96): "aris_beams_1800_telephoto_96",  # BeamWidths_ARIS_Telephoto_96.h
    (1, 0, 64): "aris_beams_3000_standard_64",  # BeamWidths_ARIS3000_64.h
    (1, 0, 128): "aris_beams_3000_standard_128",  # BeamWidths_ARIS3000_128.h
}

# A file with no complete frame whose first frame header claims more samples per beam
# than this is taken as corrupt, not truncated (ARIS frames hold a few thousand samples).
_MAX_PLAUSIBLE_SAMPLES_PER_BEAM = 4096

_REQUIRED_SOUND_SPEED_MPS = (1000.0, 2500.0)


@dataclass(frozen=True)
class ArisBeamTable:
    """A per-lens ARIS beam-angle table, in the SDK's own convention.

    Attributes
    ----------
    name : str
        Table name (the package data file stem, e.g. ``"aris_beams_telephoto_48"``).
    center_deg, left_deg, right_deg : ndarray of float64, shape (n_beams,)
        Beam centre and edges in degrees, indexed by stored beam number. ARIS
        convention: beam 0 is the right-most beam and has the most negative angle;
        ``left_deg`` is the smaller edge. The edges do not tile the fan.
    """

    name: str
    center_deg: NDArray[np.float64]
    left_deg: NDArray[np.float64]
    right_deg: NDArray[np.float64]

    @property
    def n_beams(self) -> int:
        """Number of beams in the table."""
        return int(self.center_deg.shape[0])

    @property
    def bearings_rad(self) -> NDArray[np.float64]:
        """Beam centres as sonoptic bearings (radians, positive = right), stored order."""
        return -np.radians(self.center_deg)

    @property
    def beam_widths_rad(self) -> NDArray[np.float64]:
        """Edge-to-edge width of each beam (``right_deg - left_deg``) in radians."""
        return np.radians(self.right_deg - self.left_deg)


_TABLE_CACHE: dict[str, ArisBeamTable] = {}


def _load_table(name: str) -> ArisBeamTable:
    cached = _TABLE_CACHE.get(name)
    if cached is not None:
        return cached
    path = _DATA_DIR / f"{name}.csv"
    rows = [
        line.split(",")
        for line in path.read_text(encoding="utf-8").splitlines()
        if line.strip() and not line.startswith("#")
    ]
    if rows[0] != ["beam", "center_deg", "left_deg", "right_deg"]:
        raise RuntimeError(f"corrupt package data file {path}: header {rows[0]!r}")
    values = np.array([[float(v) for v in row] for row in rows[1:]], dtype=np.float64)
    if not np.array_equal(values[:, 0], np.arange(len(values))):
        raise RuntimeError(f"corrupt package data file {path}: beam column is not 0..n-1")
    table = ArisBeamTable(
        name=name,
        center_deg=values[:, 1].copy(),
        left_deg=values[:, 2].copy(),
        right_deg=values[:, 3].copy(),
    )
    for arr in (table.center_deg, table.left_deg, table.right_deg):
        arr.flags.writeable = False
    _TABLE_CACHE[name] = table
    return table


def beam_count_from_ping_mode(ping_mode: int) -> int:
    """Number of beams an ARIS sonar produces in ``ping_mode``.

    Parameters
    ----------
    ping_mode : int
        The frame header's ``PingMode`` field.

    Returns
    -------
    int
        48 for modes 1-2, 96 for 3-5, 64 for 6-8, 128 for 9-12.

    Raises
    ------
    ValueError
        For any other ping mode.
    """
    if 1 <= ping_mode <= 2:
        return 48
    if 3 <= ping_mode <= 5:
        return 96
    if 6 <= ping_mode <= 8:
        return 64
    if 9 <= ping_mode <= 12:
        return 128
    raise ValueError(f"ping_mode must be 1..12, got {ping_mode}")


def beam_table(system_type: int, large_lens: int, beam_count: int) -> ArisBeamTable:
    """The beam-angle table for one ARIS system, lens and beam count.

    Parameters
    ----------
    system_type : int
        ``TheSystemType`` (0 = ARIS 1800, 1 = ARIS 3000, 2 = ARIS 1200).
    large_lens : int
        ``LargeLens`` (1 = telephoto lens).
    beam_count : int
        Beams per frame (from ``PingMode``).

    Returns
    -------
    ArisBeamTable

    Raises
    ------
    KeyError
        If sonoptic ships no table for this combination.

    Notes
    -----
    The shipped tables (``(TheSystemType, LargeLens, beams)`` -> table):

    * ``(0, 0, 48)``, ``(2, 0, 48)``: ``aris_beams_1800_1200_standard_48``
    * ``(0, 1, 48)``, ``(2, 1, 48)``: ``aris_beams_telephoto_48``
    * ``(0, 0, 96)``: ``aris_beams_1800_standard_96``
    * ``(0, 1, 96)``: ``aris_beams_1800_telephoto_96``
    * ``(1, 0, 64)``: ``aris_beams_3000_standard_64``
    * ``(1, 0, 128)``: ``aris_beams_3000_standard_128``

    References
    ----------
    .. [1] Sound Metrics, ARIS file SDK, ``beam-width-metrics/BeamWidths_*.h`` and
       ``docs/understanding-aris-data.md`` ("Beam Spacing"),
       https://github.com/SoundMetrics/aris-file-sdk
    """
    key = (int(system_type), int(large_lens), int(beam_count))
    name = _LENS_TABLES.get(key)
    if name is None:
        system = _SYSTEM_NAMES.get(key[0], f"unknown system type {key[0]}")
        lens = {0: "standard", 1: "telephoto"}.get(key[1], "unknown")
        raise KeyError(
            f"no ARIS beam-angle table for {system} (TheSystemType={key[0]}), {lens} lens "
            f"(LargeLens={key[1]}), {key[2]} beams; available: "
            + ", ".join(f"(TheSystemType={s}, LargeLens={lz}, beams={b})"
                        for s, lz, b in sorted(_LENS_TABLES))
        )
    return _load_table(name)


def nominal_frequency_hz(system_type: int, frequency_hi_lo: int) -> float | None:
    """Nominal operating frequency of an ARIS model, or ``None`` when unknown.

    ARIS files do not store the acoustic frequency, only ``FrequencyHiLow``. The values
    are the models' nominal frequencies from Sound Metrics' product specifications
    (the model number is the high frequency in kHz): ARIS 1200 1.2/0.7 MHz, ARIS 1800
    1.8/1.1 MHz, ARIS 3000 3.0/1.8 MHz.

    Parameters
    ----------
    system_type : int
        ``TheSystemType`` (0 = ARIS 1800, 1 = ARIS 3000, 2 = ARIS 1200).
    frequency_hi_lo : int
        ``FrequencyHiLow`` (1 = high frequency, 0 = low frequency).
    """
    return _NOMINAL_FREQUENCY_HZ.get((int(system_type), int(frequency_hi_lo)))


def _unpack(fields: dict[str, tuple[int, str]], buf: bytes) -> dict[str, Any]:
    return {name: struct.unpack_from("<" + code, buf, off)[0]
            for name, (off, code) in fields.items()}


class ArisFile(BinaryFileSource):
    """A lazily decoded ARIS ``.aris`` recording.

    Opening reads the file header and the first frame header, checks the signatures,
    works out the frame geometry and the number of complete frames from the file size,
    and selects the lens table (a missing one is reported by :meth:`info` and raised
    when a frame is decoded). ``aris[i]`` decodes frame ``i`` (file order).

    Parameters
    ----------
    path : str or path-like
        The ``.aris`` file.

    Attributes
    ----------
    file_header : dict
        The file header fields ``Version``, ``FrameCount``, ``NumRawBeams``,
        ``SamplesPerChannel``, ``Reverse``, ``SN`` as stored (hints only).
    beam_count, samples_per_beam : int
        Frame geometry (from the first frame header; every frame must agree).
    frame_bytes : int
        Bytes per frame, header included.
    truncated_bytes : int
        Bytes after the last complete frame (a partially written frame), 0 normally.
    lens_table : ArisBeamTable or None
        The beam-angle table in use; ``None`` when sonoptic has none for the file's
        ``(TheSystemType, LargeLens, beam_count)``.
    lens_table_error : SonarFormatError or None
        Why there is no lens table (raised when a frame is decoded), else ``None``.

    Raises
    ------
    SonarFormatError
        If the file is shorter than its header, a signature is wrong, ``PingMode`` is
        unknown, the geometry is impossible, or the file holds no complete frame and
        frame 0's size claim is implausible (see the module notes). Reading a frame
        raises it too when that frame's header is bad (signature, a geometry differing
        from frame 0, ``ReorderedSamples`` not 1, ``SamplePeriod`` 0, or ``SoundSpeed``
        outside 1000-2500 m/s or not finite) or no lens table fits.

    Warns
    -----
    TruncatedFileWarning
        If the file ends inside a frame (the incomplete tail frame is excluded).

    Notes
    -----
    Frame metadata keys: ``file_frame`` (position in the file), ``frame_index``
    (``FrameIndex``), ``timestamp_us`` (``FrameTime``), ``sonar_timestamp_us``,
    ``ping_mode``, ``beam_count``, ``samples_per_beam``, ``sample_period_us``,
    ``sample_start_delay_us``, ``sound_speed_m_s``, ``range_start_m``,
    ``sample_length_m``, ``range_end_m``, ``frequency_hi_lo``, ``large_lens``,
    ``system_type``, ``system_name``, ``serial_number``, ``reordered_samples``,
    ``salinity``, ``receiver_gain_db``, ``frame_rate``, ``legacy_window_start_m``,
    ``legacy_window_length_m``, ``lens_table``, ``frequency_is_nominal``,
    ``value_range_db`` (``[0, 80]``: sample 0-255 maps to 0-80 dB).

    ``frequency_hz`` is the model's nominal frequency (see
    :func:`nominal_frequency_hz`), e.g. 1.2 MHz for an ARIS 1200 in high-frequency
    mode. ``ReorderedSamples = 0`` (live, not yet reordered data) is rejected.

    References
    ----------
    .. [1] Sound Metrics, ARIS file SDK (file and frame header definitions,
       ``docs/understanding-aris-data.md``), https://github.com/SoundMetrics/aris-file-sdk

    Examples
    --------
    >>> with open_aris("sample.aris") as aris:          # doctest: +SKIP
    ...     frame = aris[0]
    ...     frame.shape
    (2000, 48)
    """

    format = "aris"

    # ------------------------------------------------------------------ opening
    def _error(self, message: str, *, offset: int | None = None,
               field: str | None = None) -> SonarFormatError:
        return SonarFormatError(self.path, message, offset=offset, field=field)

    def _open(self) -> None:
        assert self._fh is not None
        self._fh.seek(0, 2)
        self.file_size = int(self._fh.tell())
        if self.file_size < FILE_HEADER_BYTES:
            raise self._error(
                f"file is {self.file_size} bytes, shorter than the "
                f"{FILE_HEADER_BYTES}-byte ARIS file header"
            )
        fhead = self._read_at(0, FILE_HEADER_BYTES)
        self.file_header: dict[str, int] = _unpack(_FILE_FIELDS, fhead)
        if self.file_header["Version"] != ARIS_SIGNATURE:
            raise self._error(
                f"expected ARIS file signature 0x{ARIS_SIGNATURE:08X} ('DDF_05'), got "
                f"0x{self.file_header['Version']:08X}; not an .aris file",
                offset=0, field="Version",
            )
        self.reverse = int(self.file_header["Reverse"])
        self.truncated_bytes = 0
        self.beam_count = 0
        self.samples_per_beam = 0
        self.frame_bytes = 0
        self._n_frames = 0
        self.lens_table: ArisBeamTable | None = None
        self.lens_table_error: SonarFormatError | None = None
        body = self.file_size - FILE_HEADER_BYTES
        if body == 0:
            return
        if body < FRAME_HEADER_BYTES:
            self.truncated_bytes = body
            warnings.warn(
                f"{self.path}: file ends inside the first frame header ({body} of "
                f"{FRAME_HEADER_BYTES} bytes); no complete frame",
                TruncatedFileWarning, stacklevel=3,
            )
            return
        first = self._frame_header(0, FILE_HEADER_BYTES)
        self.beam_count = self._beam_count(first, FILE_HEADER_BYTES)
        self.samples_per_beam = int(first["SamplesPerBeam"])
        if self.samples_per_beam < 1:
            raise self._error(
                f"SamplesPerBeam must be >= 1, got {self.samples_per_beam}",
                offset=FILE_HEADER_BYTES + _FRAME_FIELDS["SamplesPerBeam"][0],
                field="SamplesPerBeam",
            )
        self.frame_bytes = FRAME_HEADER_BYTES + self.beam_count * self.samples_per_beam
        self._n_frames, self.truncated_bytes = divmod(body, self.frame_bytes)
        if self._n_frames == 0:
            self._check_first_frame_claim(first, body)
        elif self._n_frames > 1:
            # Frame 0's size claim must land on frame 1's header; a corrupt
            # SamplesPerBeam or PingMode would otherwise invent a different frame count.
            nxt = FILE_HEADER_BYTES + self.frame_bytes
            if self._read_at(nxt + _FRAME_FIELDS["Version"][0], 4) != _SIGNATURE_BYTES:
                raise self._error(
                    f"frame 0 claims {self.beam_count} beams x {self.samples_per_beam} "
                    f"samples, but no frame header follows at byte {nxt}",
                    offset=FILE_HEADER_BYTES + _FRAME_FIELDS["SamplesPerBeam"][0],
                    field="SamplesPerBeam",
                )
        if self.truncated_bytes:
            warnings.warn(
                f"{self.path}: file ends {self.truncated_bytes} bytes into frame "
                f"{self._n_frames} (of {self.frame_bytes} bytes per frame); the incomplete "
                f"tail frame is excluded, {self._n_frames} complete frames remain",
                TruncatedFileWarning, stacklevel=3,
            )
        try:
            self.lens_table = self._lens_table(first, FILE_HEADER_BYTES)
        except SonarFormatError as exc:
            # Open anyway: the header, frame count and ranges stay inspectable; decoding a
            # frame (which needs the bearings) raises this error.
            self.lens_table_error = exc
        if self.reverse:
            warnings.warn(
                f"{self.path}: file header Reverse={self.reverse}; assuming the beams are "
                "stored left to right (column 0 left-most), which is not verified on real "
                "data",
                UserWarning, stacklevel=3,
            )

    def _check_first_frame_claim(self, head: dict[str, Any], body: int) -> None:
        """Reject an implausible frame size when the file holds no complete frame."""
        spb, beams = self.samples_per_beam, self.beam_count
        hint_beams = int(self.file_header["NumRawBeams"])
        hint_spb = int(self.file_header["SamplesPerChannel"])
        field = "SamplesPerBeam"
        if spb > _MAX_PLAUSIBLE_SAMPLES_PER_BEAM:
            reason = f"more than the plausible {_MAX_PLAUSIBLE_SAMPLES_PER_BEAM} samples per beam"
        elif hint_spb and hint_spb != spb:
            reason = f"the file header's SamplesPerChannel is {hint_spb}"
        elif hint_beams and hint_beams != beams:
            reason = f"the file header's NumRawBeams is {hint_beams}"
            field = "PingMode"
        else:
            return
        raise self._error(
            f"frame 0 header claims {self.frame_bytes} bytes per frame (SamplesPerBeam "
            f"{spb} x {beams} beams from PingMode {head['PingMode']}, plus the "
            f"{FRAME_HEADER_BYTES}-byte header) but the file holds only {body} bytes after "
            f"the file header and no complete frame; {reason}, so the frame header is "
            "corrupt rather than the file truncated",
            offset=FILE_HEADER_BYTES + _FRAME_FIELDS[field][0], field=field,
        )

    def _frame_header(self, index: int, offset: int) -> dict[str, Any]:
        head = _unpack(_FRAME_FIELDS, self._read_at(offset, FRAME_HEADER_BYTES))
        if head["Version"] != ARIS_SIGNATURE:
            raise self._error(
                f"frame {index}: expected frame header signature 0x{ARIS_SIGNATURE:08X}, "
                f"got 0x{head['Version']:08X}",
                offset=offset + _FRAME_FIELDS["Version"][0], field="Version",
            )
        return head

    def _beam_count(self, head: dict[str, Any], offset: int) -> int:
        try:
            return beam_count_from_ping_mode(int(head["PingMode"]))
        except ValueError:
            raise self._error(
                f"unknown PingMode {head['PingMode']} (expected 1..12)",
                offset=offset + _FRAME_FIELDS["PingMode"][0], field="PingMode",
            ) from None

    def _lens_table(self, head: dict[str, Any], offset: int) -> ArisBeamTable:
        try:
            return beam_table(int(head["TheSystemType"]), int(head["LargeLens"]),
                              self.beam_count)
        except KeyError as exc:
            raise self._error(
                str(exc.args[0]), offset=offset + _FRAME_FIELDS["LargeLens"][0],
                field="TheSystemType/LargeLens",
            ) from None

    # ------------------------------------------------------------------ reading
    def __len__(self) -> int:
        return self._n_frames

    def frame_offset(self, index: int) -> int:
        """Byte offset of frame ``index``'s header in the file."""
        return FILE_HEADER_BYTES + index * self.frame_bytes

    def _frame_geometry(self, index: int) -> tuple[int, dict[str, Any], dict[str, Any]]:
        """Read and check frame ``index``'s header: ``(offset, header, geometry)``."""
        offset = self.frame_offset(index)
        head = self._frame_header(index, offset)

        def at(name: str) -> int:
            return offset + _FRAME_FIELDS[name][0]

        beams = self._beam_count(head, offset)
        samples = int(head["SamplesPerBeam"])
        if beams != self.beam_count or samples != self.samples_per_beam:
            raise self._error(
                f"frame {index}: geometry {samples} samples x {beams} beams (PingMode "
                f"{head['PingMode']}) differs from frame 0's {self.samples_per_beam} x "
                f"{self.beam_count}; files whose frame size changes are not supported",
                offset=at("SamplesPerBeam"), field="SamplesPerBeam/PingMode",
            )
        if head["ReorderedSamples"] != 1:
            raise self._error(
                f"frame {index}: ReorderedSamples={head['ReorderedSamples']}; only "
                "reordered data (1, as in every .aris recording) is supported",
                offset=at("ReorderedSamples"), field="ReorderedSamples",
            )
        c = float(head["SoundSpeed"])
        lo, hi = _REQUIRED_SOUND_SPEED_MPS
        if not (math.isfinite(c) and lo <= c <= hi):
            raise self._error(
                f"frame {index}: SoundSpeed {c!r} m/s outside the plausible {lo:g}..{hi:g}",
                offset=at("SoundSpeed"), field="SoundSpeed",
            )
        period_us = int(head["SamplePeriod"])
        if period_us < 1:
            raise self._error(f"frame {index}: SamplePeriod must be >= 1 us, got {period_us}",
                              offset=at("SamplePeriod"), field="SamplePeriod")
        delay_us = int(head["SampleStartDelay"])
        range_start_m = delay_us * 1e-6 * c / 2
        sample_length_m = period_us * 1e-6 * c / 2
        range_end_m = range_start_m + period_us * samples * 1e-6 * c / 2
        ranges_m = range_start_m + np.arange(samples, dtype=np.float64) * sample_length_m
        geometry = {
            "beams": beams, "samples": samples, "sound_speed": c, "period_us": period_us,
            "delay_us": delay_us, "range_start_m": range_start_m,
            "sample_length_m": sample_length_m, "range_end_m": range_end_m,
            "ranges_m": ranges_m,
            "frequency_hz": nominal_frequency_hz(int(head["TheSystemType"]),
                                                 int(head["FrequencyHiLow"])),
        }
        return offset, head, geometry

    def _read(self, index: int) -> SonarFrame:
        offset, head, g = self._frame_geometry(index)
        table = self._lens_table(head, offset)
        beams, samples, c = g["beams"], g["samples"], g["sound_speed"]
        period_us, delay_us = g["period_us"], g["delay_us"]
        range_start_m, sample_length_m = g["range_start_m"], g["sample_length_m"]
        range_end_m, ranges_m = g["range_end_m"], g["ranges_m"]

        payload = bytearray(beams * samples)
        assert self._fh is not None
        self._fh.seek(offset + FRAME_HEADER_BYTES)
        got = self._fh.readinto(payload)
        if got != len(payload):
            raise self._error(
                f"frame {index}: expected {len(payload)} sample bytes, got {got} (file "
                "changed while open?)",
                offset=offset + FRAME_HEADER_BYTES,
            )
        intensity = np.frombuffer(payload, dtype=np.uint8).reshape(samples, beams)

        bearings = table.bearings_rad if not self.reverse else -table.bearings_rad
        system_type = int(head["TheSystemType"])
        freq_hl = int(head["FrequencyHiLow"])
        frequency = g["frequency_hz"]
        metadata: dict[str, Any] = {
            "file_frame": index,
            "frame_index": int(head["FrameIndex"]),
            "timestamp_us": int(head["FrameTime"]),
            "sonar_timestamp_us": int(head["sonarTimeStamp"]),
            "ping_mode": int(head["PingMode"]),
            "beam_count": beams,
            "samples_per_beam": samples,
            "sample_period_us": period_us,
            "sample_start_delay_us": delay_us,
            "sound_speed_m_s": c,
            "range_start_m": range_start_m,
            "sample_length_m": sample_length_m,
            "range_end_m": range_end_m,
            "frequency_hi_lo": freq_hl,
            "large_lens": int(head["LargeLens"]),
            "system_type": system_type,
            "system_name": _SYSTEM_NAMES.get(system_type, "unknown"),
            "serial_number": int(head["SonarSerialNumber"]),
            "reordered_samples": int(head["ReorderedSamples"]),
            "salinity": int(head["Salinity"]),
            "receiver_gain_db": int(head["ReceiverGain"]),
            "frame_rate": float(head["FrameRate"]),
            "legacy_window_start_m": float(head["WindowStart"]),
            "legacy_window_length_m": float(head["WindowLength"]),
            "lens_table": table.name,
            "frequency_is_nominal": True,
            "value_range_db": [0.0, 80.0],
            "file_reverse": self.reverse,
        }
        try:
            return SonarFrame(
                intensity=intensity,
                bearings_rad=bearings,
                ranges_m=ranges_m,
                timestamp_ns=int(head["FrameTime"]) * 1000,
                sound_speed_mps=c,
                frequency_hz=frequency,
                beam_widths_rad=table.beam_widths_rad,
                metadata=metadata,
            )
        except FrameValidationError as exc:  # defensive: the checks above should cover it
            raise self._error(f"frame {index}: {exc}", offset=offset) from exc

    # ------------------------------------------------------------------ misc
    def info(self) -> dict[str, Any]:
        """Base summary plus the file-header hints, the lens table and any truncated tail.

        Without a lens table for the file's system, lens and beam count, the summary is
        built from frame 0's header alone (no bearings); ``lens_table`` is then ``None``
        and ``lens_table_missing`` says which table is missing.
        """
        if self.lens_table is None and self._n_frames:
            out: dict[str, Any] = {"file": str(self.path), "format": self.format,
                                   "kind": "sonar", "frames": self._n_frames}
            _, head, g = self._frame_geometry(0)
            out.update(
                n_beams=g["beams"], n_ranges=g["samples"], dtype="uint8",
                range_min_m=float(g["ranges_m"][0]), range_max_m=float(g["ranges_m"][-1]),
                sound_speed_mps=g["sound_speed"], frequency_hz=g["frequency_hz"],
                timestamp_ns=int(head["FrameTime"]) * 1000,
            )
        else:
            out = super().info()
        out["file_header"] = dict(self.file_header)
        out["frame_count_from_file_size"] = self._n_frames
        out["truncated_bytes"] = self.truncated_bytes
        if self.lens_table is not None:
            out["lens_table"] = self.lens_table.name
        elif self.lens_table_error is not None:
            out["lens_table"] = None
            out["lens_table_missing"] = self.lens_table_error.reason
        return out

    def __repr__(self) -> str:
        return (f"ArisFile({str(self.path)!r}, frames={self._n_frames}, "
                f"beams={self.beam_count}, samples={self.samples_per_beam})")


def open_aris(path: str | Path) -> ArisFile:
    """Open an ARIS ``.aris`` recording (see :class:`ArisFile`).

    Parameters
    ----------
    path : str or path-like
        The ``.aris`` file.

    Returns
    -------
    ArisFile
        A lazy frame sequence; use it as a context manager to close the file.
    """
    return ArisFile(path)
