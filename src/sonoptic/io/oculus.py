"""Reader for raw Blueprint Subsea Oculus message files.

The file is a plain run of Oculus network messages with nothing between them (as
written by liboculus and similar loggers). Every message starts with a 16-byte header
(packed, little-endian): ``oculusId`` (0x4F53), ``srcDeviceId``, ``dstDeviceId``,
``msgId``, ``msgVersion`` (uint16 each), ``payloadSize`` (uint32), ``spare`` (uint16); the
next message starts ``16 + payloadSize`` bytes later. Opening indexes every message;
only ``SimplePingResult`` messages (``msgId`` 0x23) become frames, the others are
counted (see :meth:`OculusFile.info`) and skipped.

Two ping layouts are decoded:

* ``msgVersion`` 0, ``OculusSimplePingResult`` ("V1"): 37-byte fire message copy, 69
  bytes of ping fields (122 bytes with the header), bearing table at byte 122.
* ``msgVersion`` 2, ``OculusSimplePingResult2``: an 89-byte fire message (adds
  ``extFlags``, ``beaconLocatorFrequency`` and reserved words), then heading, pitch and
  roll, ``pingStartTime`` as a double and four spare words before ``imageOffset``: 202
  bytes, bearing table at byte 202. No real V2 file was available; this layout is
  tested on synthetic packets only.

Any other version raises :class:`~sonoptic.errors.SonarFormatError` ("unsupported
version").

Conventions of this reader
--------------------------
* **Image**: ``nRanges`` rows of ``stride`` bytes at ``imageOffset`` from the message
  start. The value size comes from ``dataSize`` (0: 8-bit, 1: 16-bit, 2: 24-bit,
  3: 32-bit, unsigned little-endian); when flag bit 2 (send gain) is set, every row
  starts with a 4-byte gain, so ``stride = nBeams * value_size (+ 4)``. ``imageSize``
  must equal ``nRanges * stride``. Values are returned raw (uint8, uint16 or uint32);
  the per-row gains (float32, as liboculus reads them) go into
  ``metadata["row_gains"]`` and are **not** applied.
* **Ranges**: range line ``i`` covers about ``[i, i + 1] * rangeResolution``; this
  reader puts its centre at ``(i + 0.5) * rangeResolution``.
* **Bearings**: the packet's int16 table in 0.01 degree, converted to radians and kept
  in packet order. The packet does not say which side negative bearings are on; this
  reader assumes the sign is sonoptic's (positive = right/starboard).
* **Time**: the packet carries no absolute time (``pingStartTime`` is a sonar-relative
  counter, undocumented in V1, seconds since power-up in V2), so ``timestamp_ns`` is 0
  and the raw value is in ``metadata["ping_start_time"]``.
* A file cut inside a message: the incomplete tail message is excluded with a
  :class:`~sonoptic.errors.TruncatedFileWarning`; the complete messages stay readable.
* **Truncation or corruption.** When the file holds no complete message and the first
  header's ``payloadSize`` reaches past the end of the file, the claim is trusted as a
  truncated message (warning, zero pings) only if it is plausible: ``payloadSize`` is
  at most 64 MiB and, for a ``SimplePingResult`` of version 0 or 2, at least its fixed
  part and, when that part is in the file, confirmed by the ping's own ``messageSize``
  or ``imageOffset + imageSize`` (either must equal ``16 + payloadSize``). Otherwise
  :class:`~sonoptic.errors.SonarFormatError` names ``payloadSize`` and its offset.
  With at least one complete message a cut tail is always treated as truncation.

References
----------
.. [1] Blueprint Subsea, Oculus ViewerSDK ``Oculus.h`` (struct layouts), as shipped in
   https://github.com/apl-ocean-engineering/liboculus (``thirdparty/Oculus/Oculus.h``).
"""

from __future__ import annotations

import math
import struct
import warnings
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sonoptic.errors import FrameValidationError, SonarFormatError, TruncatedFileWarning
from sonoptic.io.base import BinaryFileSource
from sonoptic.sonar.frame import SonarFrame, first_non_monotonic

__all__ = [
    "HEADER_BYTES",
    "MSG_SIMPLE_PING_RESULT",
    "OCULUS_ID",
    "OculusFile",
    "OculusMessage",
    "decode_simple_ping",
    "open_oculus",
]

#: The fixed ``oculusId`` that starts every message.
OCULUS_ID = 0x4F53
#: Size of the message header in bytes.
HEADER_BYTES = 16
#: ``msgId`` of ``SimplePingResult``.
MSG_SIMPLE_PING_RESULT = 0x23

_HEADER = struct.Struct("<HHHHHIH")

# Fire message part common to both versions (offsets from the message start).
_FIRE = struct.Struct("<BBBBBdddd")  # at 16: masterMode..salinity (37 bytes)

# V1 ping fields at byte 53.
_PING_V1 = struct.Struct("<IIddddIBdHHIII")
# V2: fire-message extension at byte 53 (extFlags, reserved0[2], beaconLocatorFrequency,
# reserved1[5]), then the ping fields at byte 89.
_FIRE_V2_EXT = struct.Struct("<I2II5I")
_PING_V2 = struct.Struct("<IIddddddddBdHH4IIII")

_V1_FIXED = 16 + _FIRE.size + _PING_V1.size  # 122
_V2_FIXED = 16 + _FIRE.size + _FIRE_V2_EXT.size + _PING_V2.size  # 202
assert _V1_FIXED == 122 and _V2_FIXED == 202

_FLAG_NAMES = {
    0: "range_in_metres",
    1: "data_16bit",
    2: "send_gain",
    3: "simple_return",
    4: "gain_assistance",
    6: "beams_512",
}
_VALUE_BYTES = {0: 1, 1: 2, 2: 3, 3: 4}

# Largest payloadSize trusted as a truncated first message when no message is complete.
_MAX_PLAUSIBLE_PAYLOAD = 64 * 1024 * 1024
# Offsets (from the message start) of messageSize and imageOffset/imageSize per version.
_SIZE_FIELDS = {0: (118, 110), 2: (198, 190)}


@dataclass(frozen=True)
class OculusMessage:
    """One indexed message of an Oculus file.

    Attributes
    ----------
    offset : int
        Byte offset of the message header in the file.
    msg_id, msg_version, src_device_id, dst_device_id : int
        Header fields.
    payload_size : int
        Bytes after the 16-byte header.
    """

    offset: int
    msg_id: int
    msg_version: int
    src_device_id: int
    dst_device_id: int
    payload_size: int

    @property
    def length(self) -> int:
        """Total message length in bytes (header included)."""
        return HEADER_BYTES + self.payload_size


def _flags_decoded(flags: int) -> dict[str, bool]:
    return {name: bool(flags >> bit & 1) for bit, name in _FLAG_NAMES.items()}


def decode_simple_ping(
    message: bytes | bytearray | memoryview,
    *,
    path: str | Path | None = None,
    offset: int = 0,
) -> tuple[NDArray[Any], dict[str, Any]]:
    """Decode one complete ``SimplePingResult`` message (V1 or V2).

    Parameters
    ----------
    message : bytes-like
        The whole message, header included.
    path : str or path-like, optional
        File name used in error messages.
    offset : int, optional
        Byte offset of the message in its file (for error messages).

    Returns
    -------
    image : ndarray, shape (n_ranges, n_beams)
        Raw values (uint8, uint16 or uint32), row ``i`` = range line ``i``.
    fields : dict
        Every header field (see :class:`OculusFile` for the keys), plus
        ``bearings_centideg`` (list of int) and, when the gain flag is set,
        ``row_gains`` (list of float, one per row).

    Raises
    ------
    SonarFormatError
        If the message is not a ``SimplePingResult`` of version 0 or 2, or any size,
        offset, flag or table is inconsistent.
    """
    buf = memoryview(message).cast("B")
    n = len(buf)

    def err(msg: str, rel: int | None = None, field: str | None = None) -> SonarFormatError:
        return SonarFormatError(path, msg, offset=offset + (rel or 0), field=field)

    if n < HEADER_BYTES:
        raise err(f"message is {n} bytes, shorter than the {HEADER_BYTES}-byte header")
    oculus_id, src, dst, msg_id, version, payload, _spare = _HEADER.unpack_from(buf, 0)
    if oculus_id != OCULUS_ID:
        raise err(f"expected oculusId 0x{OCULUS_ID:04X}, got 0x{oculus_id:04X}", 0,
                  "oculusId")
    if msg_id != MSG_SIMPLE_PING_RESULT:
        raise err(f"msgId 0x{msg_id:02X} is not SimplePingResult (0x23)", 6, "msgId")
    if version not in (0, 2):
        raise err(f"unsupported SimplePingResult version {version} (supported: 0 = V1, "
                  "2 = V2)", 8, "msgVersion")
    if HEADER_BYTES + payload != n:
        raise err(f"payloadSize {payload} does not match the message length {n} - 16",
                  10, "payloadSize")
    fixed = _V1_FIXED if version == 0 else _V2_FIXED
    if n < fixed:
        raise err(f"SimplePingResult V{1 if version == 0 else 2} needs at least {fixed} "
                  f"bytes, message has {n}", 10, "payloadSize")

    master, rate, net, gamma, flags, rng, gain, sos_demand, salinity = _FIRE.unpack_from(
        buf, 16)
    fields: dict[str, Any] = {
        "msg_id": msg_id,
        "msg_version": version,
        "src_device_id": src,
        "dst_device_id": dst,
        "payload_size": payload,
        "master_mode": master,
        "ping_rate": rate,
        "network_speed": net,
        "gamma_correction": gamma,
        "flags": flags,
        "flags_decoded": _flags_decoded(flags),
        "range_demand": rng,
        "gain_percent": gain,
        "speed_of_sound_demand_m_s": sos_demand,
        "salinity_ppt": salinity,
    }
    if version == 0:
        (ping_id, status, freq, temp, press, sos, start, dsize, res, n_ranges, n_beams,
         img_off, img_size, msg_size) = _PING_V1.unpack_from(buf, 53)
        o_res, o_nr, o_nb, o_io, o_is = 98, 106, 108, 110, 114
    else:
        ext_flags, r0a, r0b, beacon, *_r1 = _FIRE_V2_EXT.unpack_from(buf, 53)
        (ping_id, status, freq, temp, press, heading, pitch, roll, sos, start, dsize, res,
         n_ranges, n_beams, _s0, _s1, _s2, _s3, img_off, img_size,
         msg_size) = _PING_V2.unpack_from(buf, 89)
        o_res, o_nr, o_nb, o_io, o_is = 162, 170, 172, 190, 194
        fields.update(ext_flags=ext_flags, beacon_locator_frequency=beacon,
                      heading_deg=heading, pitch_deg=pitch, roll_deg=roll)
    fields.update(
        ping_id=ping_id,
        status=status,
        frequency_hz=freq,
        speed_of_sound_m_s=sos,
        temperature_field=temp,
        pressure_field=press,
        ping_start_time=start,
        data_size_code=dsize,
        range_resolution_m=res,
        n_ranges=n_ranges,
        n_beams=n_beams,
        image_offset=img_off,
        image_size=img_size,
        message_size=msg_size,
    )

    if n_beams < 1:
        raise err(f"nBeams must be >= 1, got {n_beams}", o_nb, "nBeams")
    if n_ranges < 1:
        raise err(f"nRanges must be >= 1, got {n_ranges}", o_nr, "nRanges")
    if not (math.isfinite(res) and res > 0):
        raise err(f"rangeResolution must be finite and > 0, got {res!r}", o_res,
                  "rangeResolution")
    fields["max_range_m"] = n_ranges * res
    if not math.isfinite(fields["max_range_m"]):
        raise err(f"rangeResolution {res!r} x nRanges {n_ranges} is not finite", o_res,
                  "rangeResolution")
    table_end = fixed + 2 * n_beams
    if table_end > n:
        raise err(f"bearing table of {n_beams} beams ends at byte {table_end}, after the "
                  f"end of the {n}-byte message", o_nb, "nBeams")
    bearings = np.frombuffer(buf, dtype="<i2", count=n_beams, offset=fixed).astype(np.int64)
    j = first_non_monotonic(bearings)
    if j is not None:
        raise err(f"bearing table is not strictly monotonic at beam {j} "
                  f"({int(bearings[j - 1])} then {int(bearings[j])} x 0.01 deg)",
                  fixed + 2 * j, "bearings")
    if np.any(np.abs(bearings) >= 18000):
        raise err("bearings must lie within +-180 deg, got "
                  f"[{bearings.min() / 100}, {bearings.max() / 100}] deg", fixed, "bearings")
    fields["bearings_centideg"] = bearings.tolist()

    value_bytes = _VALUE_BYTES.get(dsize)
    if value_bytes is None:
        raise err(f"unknown dataSize code {dsize} (expected 0..3)", o_res - 1, "dataSize")
    gain_bytes = 4 if flags & 0b100 else 0
    stride = n_beams * value_bytes + gain_bytes
    if img_size != n_ranges * stride:
        raise err(
            f"imageSize {img_size} != nRanges {n_ranges} x stride {stride} (nBeams "
            f"{n_beams} x {value_bytes} bytes (dataSize {dsize}, flags 0x{flags:02X})"
            + (" + 4 gain bytes" if gain_bytes else "") + ")",
            o_is, "imageSize",
        )
    if img_off < table_end or img_off + img_size > n:
        raise err(f"image at imageOffset {img_off} with imageSize {img_size} lies outside "
                  f"bytes {table_end}..{n} of the message", o_io, "imageOffset")
    raw = np.frombuffer(buf, dtype=np.uint8, count=img_size, offset=img_off)
    rows = raw.reshape(n_ranges, stride)
    if gain_bytes:
        fields["row_gains"] = (
            np.ascontiguousarray(rows[:, :4]).view("<f4").reshape(n_ranges)
            .astype(np.float64).tolist()
        )
    values = rows[:, gain_bytes:]
    if value_bytes == 1:
        image: NDArray[Any] = values.copy()
    elif value_bytes == 2:
        image = np.ascontiguousarray(values).view("<u2").astype(np.uint16)
    elif value_bytes == 4:
        image = np.ascontiguousarray(values).view("<u4").astype(np.uint32)
    else:  # 24-bit little-endian
        b = values.reshape(n_ranges, n_beams, 3).astype(np.uint32)
        image = b[..., 0] | (b[..., 1] << 8) | (b[..., 2] << 16)
    return image, fields


class OculusFile(BinaryFileSource):
    """A lazily decoded file of concatenated Oculus messages.

    Opening walks the message headers (16 bytes each) and indexes every message;
    ``oculus[i]`` decodes the ``i``-th ``SimplePingResult``.

    Parameters
    ----------
    path : str or path-like
        The raw message file (e.g. liboculus's ``.raw`` test data).

    Attributes
    ----------
    messages : list of OculusMessage
        Every complete message, in file order.
    pings : list of OculusMessage
        The ``SimplePingResult`` messages (the frames).
    skipped : collections.Counter
        Count of the non-ping messages by ``msgId``.
    truncated_bytes : int
        Bytes of an incomplete tail message (excluded), 0 normally.

    Raises
    ------
    SonarFormatError
        If a message does not start with ``oculusId`` 0x4F53 (the chain of messages is
        broken), a ping message has an unsupported version, or the file holds no
        complete message and the first one's ``payloadSize`` is implausible (see the
        module notes).

    Warns
    -----
    TruncatedFileWarning
        If the file ends inside a message (it is excluded).

    Notes
    -----
    Frame metadata keys: ``ping_index``, ``byte_offset``, ``byte_length``, ``msg_id``,
    ``msg_version``, ``src_device_id``, ``dst_device_id``, ``payload_size``,
    ``ping_id``, ``status``, ``master_mode``, ``ping_rate``, ``network_speed``,
    ``gamma_correction``, ``flags``, ``flags_decoded`` (dict of the named bits),
    ``range_demand``, ``gain_percent``, ``speed_of_sound_demand_m_s``,
    ``salinity_ppt``, ``frequency_hz``, ``speed_of_sound_m_s``,
    ``temperature_field``, ``pressure_field`` (meaningless in some V1 packets),
    ``ping_start_time``, ``data_size_code``, ``range_resolution_m``, ``n_ranges``,
    ``n_beams``, ``max_range_m`` (``n_ranges * range_resolution_m``),
    ``image_offset``, ``image_size``, ``message_size``, ``bearings_centideg``,
    ``range_rule`` and, when present, ``row_gains`` and the V2 fields ``heading_deg``,
    ``pitch_deg``, ``roll_deg``, ``ext_flags``, ``beacon_locator_frequency``.

    ``frequency_hz`` and ``sound_speed_mps`` of the frame are set only when the packet's
    values are finite and positive.
    """

    format = "oculus"

    def _open(self) -> None:
        assert self._fh is not None
        fh = self._fh
        fh.seek(0, 2)
        size = int(fh.tell())
        self.file_size = size
        self.messages: list[OculusMessage] = []
        self.truncated_bytes = 0
        pos = 0
        while pos < size:
            fh.seek(pos)
            head = fh.read(HEADER_BYTES)
            if len(head) < HEADER_BYTES:
                self._truncated(pos, size, "inside a message header")
                break
            oculus_id, src, dst, msg_id, version, payload, _ = _HEADER.unpack(head)
            if oculus_id != OCULUS_ID:
                raise SonarFormatError(
                    self.path,
                    f"expected oculusId 0x{OCULUS_ID:04X} at the start of message "
                    f"{len(self.messages)}, got 0x{oculus_id:04X}; not an Oculus message "
                    "file, or the previous message's payloadSize is wrong",
                    offset=pos, field="oculusId",
                )
            end = pos + HEADER_BYTES + payload
            if end > size and not self.messages:
                self._check_first_claim(head, size)
            if end > size:
                self._truncated(pos, size, f"inside message {len(self.messages)} "
                                f"(payloadSize {payload})")
                break
            if msg_id == MSG_SIMPLE_PING_RESULT and version not in (0, 2):
                raise SonarFormatError(
                    self.path,
                    f"message {len(self.messages)}: unsupported SimplePingResult version "
                    f"{version} (supported: 0 = V1, 2 = V2)",
                    offset=pos + 8, field="msgVersion",
                )
            self.messages.append(OculusMessage(pos, msg_id, version, src, dst, payload))
            pos = end
        self.pings = [m for m in self.messages if m.msg_id == MSG_SIMPLE_PING_RESULT]
        self.skipped: Counter[int] = Counter(
            m.msg_id for m in self.messages if m.msg_id != MSG_SIMPLE_PING_RESULT)

    def _check_first_claim(self, head: bytes, size: int) -> None:
        """Reject an implausible payloadSize when the file holds no complete message."""
        assert self._fh is not None
        _, _, _, msg_id, version, payload, _ = _HEADER.unpack(head)
        reason = ""
        if payload > _MAX_PLAUSIBLE_PAYLOAD:
            reason = f"more than the plausible {_MAX_PLAUSIBLE_PAYLOAD} bytes"
        elif msg_id == MSG_SIMPLE_PING_RESULT and version in (0, 2):
            fixed = _V1_FIXED if version == 0 else _V2_FIXED
            if HEADER_BYTES + payload < fixed:
                reason = (f"less than the {fixed - HEADER_BYTES} bytes of a SimplePingResult "
                          f"V{1 if version == 0 else 2}")
            elif size >= fixed:
                o_msg, o_img = _SIZE_FIELDS[version]
                self._fh.seek(0)
                part = self._fh.read(fixed)
                (msg_size,) = struct.unpack_from("<I", part, o_msg)
                img_off, img_size = struct.unpack_from("<II", part, o_img)
                if HEADER_BYTES + payload not in (msg_size, img_off + img_size):
                    reason = (f"the ping's messageSize {msg_size} and imageOffset + imageSize "
                              f"{img_off + img_size} both disagree with 16 + payloadSize")
        if reason:
            raise SonarFormatError(
                self.path,
                f"message 0 claims payloadSize {payload} ({HEADER_BYTES + payload} bytes "
                f"with the header) but the file is {size} bytes and holds no complete "
                f"message; {reason}, so the header is corrupt (or this is not an Oculus "
                "file) rather than the file truncated",
                offset=10, field="payloadSize",
            )

    def _truncated(self, pos: int, size: int, where: str) -> None:
        self.truncated_bytes = size - pos
        warnings.warn(
            f"{self.path}: file ends {where} at byte {pos} ({self.truncated_bytes} bytes "
            f"left over); the incomplete tail message is excluded, {len(self.messages)} "
            "complete messages remain",
            TruncatedFileWarning, stacklevel=4,
        )

    def __len__(self) -> int:
        return len(self.pings)

    def read_message(self, index: int) -> bytes:
        """The raw bytes of message ``index`` (of :attr:`messages`), header included."""
        m = self.messages[index]
        return self._read_at(m.offset, m.length)

    def _read(self, index: int) -> SonarFrame:
        m = self.pings[index]
        data = self._read_at(m.offset, m.length)
        image, fields = decode_simple_ping(data, path=self.path, offset=m.offset)
        res = fields["range_resolution_m"]
        ranges = (np.arange(fields["n_ranges"], dtype=np.float64) + 0.5) * res
        bearings = np.radians(np.asarray(fields["bearings_centideg"], dtype=np.float64) / 100)
        meta: dict[str, Any] = {"ping_index": index, "byte_offset": m.offset,
                                "byte_length": m.length}
        meta.update(fields)
        meta["range_rule"] = "bin i centre = (i + 0.5) * range_resolution_m"

        def positive(v: float) -> float | None:
            return v if math.isfinite(v) and v > 0 else None

        try:
            return SonarFrame(
                intensity=image,
                bearings_rad=bearings,
                ranges_m=ranges,
                timestamp_ns=0,
                sound_speed_mps=positive(fields["speed_of_sound_m_s"]),
                frequency_hz=positive(fields["frequency_hz"]),
                metadata=meta,
            )
        except FrameValidationError as exc:  # e.g. a range step too small to resolve
            raise SonarFormatError(self.path, f"ping {index}: {exc}", offset=m.offset) from exc

    def info(self) -> dict[str, Any]:
        """Base summary plus message counts (pings, skipped by msgId) and truncation."""
        out = super().info()
        out["messages"] = len(self.messages)
        out["ping_messages"] = len(self.pings)
        out["skipped_messages"] = {f"0x{k:02X}": v for k, v in sorted(self.skipped.items())}
        out["truncated_bytes"] = self.truncated_bytes
        return out

    def __repr__(self) -> str:
        return f"OculusFile({str(self.path)!r}, pings={len(self.pings)})"


def open_oculus(path: str | Path) -> OculusFile:
    """Open a raw Oculus message file (see :class:`OculusFile`).

    Parameters
    ----------
    path : str or path-like
        The file of concatenated Oculus messages.

    Returns
    -------
    OculusFile
        A lazy sequence of the file's pings; use it as a context manager.
    """
    return OculusFile(path)
