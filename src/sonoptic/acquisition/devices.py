"""Lights and tilt servos behind one servo-controller driver interface.

Driver interface (:class:`ServoDriver`): a controller with numbered PWM channels that

* ``set_target_us(channel, pulse_us)`` -- command a pulse width,
* ``get_position_us(channel)`` -- read back the pulse width now output (while a speed
  limit ramps the output this is between the old and the new target),
* ``set_speed(channel, us_per_s)`` -- limit the ramp rate (``None``: unlimited),
* ``get_errors()`` -- the controller's error bits (0: none).

Two drivers: :class:`MaestroDriver` speaks the Pololu Maestro *compact protocol* over a
serial port (``pyserial``), :class:`SimulatedServoDriver` keeps the channels in memory
(with the same ramping) for the simulated rig, whose simulator follows the read-back
positions (see :class:`sonoptic.acquisition.rig.Rig`).

Devices on top of a driver: :class:`Light` (on / off / dim; dimmable subsea lights such
as the DeepSea SeaLite take servo-style PWM, 1100 µs = off to 1900 µs = full) and
:class:`TiltServo` (angle in degrees, soft limits of ±45° by default, rate limit via the
controller's speed setting, centre). Every command is confirmed by reading the position
back; a timeout, a garbled reply or a vanished port raises
:class:`~sonoptic.acquisition.errors.DeviceError` naming the port -- it never hangs.

Maestro compact protocol (Pololu Maestro user's guide, "Serial Servo Commands"); targets
and positions are in quarter-microseconds, 14-bit values sent as two 7-bit bytes:

============== ================================ =================
command        bytes sent                       reply
============== ================================ =================
Set Target     ``0x84, ch, low7, high7``        none
Set Speed      ``0x87, ch, low7, high7``        none (0.25 µs / 10 ms units, 0 = unlimited)
Get Position   ``0x90, ch``                     2 bytes, little-endian, 0.25 µs
Get Errors     ``0xA1``                         2 bytes, little-endian error bits
============== ================================ =================

References
----------
.. [1] Pololu, "Maestro Servo Controller User's Guide", section 5.e "Serial Servo
       Commands" (compact protocol).
.. [2] DeepSea Power & Light, SeaLite LED lights: PWM dimming input 1100-1900 µs.
"""

from __future__ import annotations

import math
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Literal

from sonoptic.acquisition.errors import DeviceError

__all__ = [
    "LIGHT_FULL_US",
    "LIGHT_OFF_US",
    "Device",
    "DeviceState",
    "Light",
    "MaestroDriver",
    "ServoDriver",
    "SimulatedServoDriver",
    "TiltServo",
]

#: Pulse width of a dimmable light switched off / at full power (µs).
LIGHT_OFF_US = 1100.0
LIGHT_FULL_US = 1900.0
#: Error bits of the Maestro (``Get Errors``), for messages.
MAESTRO_ERRORS = {
    0: "serial signal error", 1: "serial overrun error", 2: "serial buffer full",
    3: "serial CRC error", 4: "serial protocol error", 5: "serial timeout",
    6: "script stack error", 7: "script call stack error", 8: "script program counter error",
}


class ServoDriver(ABC):
    """A PWM servo controller with numbered channels (see the module notes)."""

    #: Port or identifier, used in every error message.
    port: str = ""
    #: Number of channels.
    channels: int = 0

    @abstractmethod
    def set_target_us(self, channel: int, pulse_us: float) -> None:
        """Command pulse width ``pulse_us`` on ``channel``."""

    @abstractmethod
    def get_position_us(self, channel: int) -> float:
        """The pulse width now output on ``channel``."""

    @abstractmethod
    def set_speed(self, channel: int, us_per_s: float | None) -> None:
        """Limit the ramp rate of ``channel`` (``None``: unlimited)."""

    @abstractmethod
    def get_errors(self) -> int:
        """The controller's error bits (0 when none); reading clears them."""

    def close(self) -> None:  # noqa: B027 - optional hook, most drivers hold a port
        """Release the port."""

    def check_channel(self, channel: int) -> int:
        if isinstance(channel, bool) or not isinstance(channel, int) or \
                not 0 <= channel < self.channels:
            raise DeviceError(self.port, f"channel {channel!r} out of range 0..{self.channels - 1}")
        return channel

    def __enter__(self) -> ServoDriver:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _quarters(pulse_us: float, port: str) -> int:
    q = int(round(float(pulse_us) * 4))
    if not 0 <= q < 2**14:
        raise DeviceError(port, f"pulse width {pulse_us!r} µs outside 0..4095.75 µs")
    return q


class MaestroDriver(ServoDriver):
    """Pololu Maestro over a serial port, compact protocol.

    Parameters
    ----------
    port : str
        Serial device (``/dev/ttyACM0``; the Maestro's "Command Port").
    baudrate : int
        Ignored by the Maestro's USB port, used on its TTL port (default 9600).
    channels : int
        Channels of the model (6, 12, 18 or 24).
    timeout_s : float
        Reply timeout; an incomplete reply after it raises :class:`DeviceError`.
    min_us, max_us : float
        Plausible pulse widths; a read-back outside them is a garbled reply.

    Raises
    ------
    DeviceError
        If the port cannot be opened (missing device, permissions), naming it.
    """

    def __init__(self, port: str, *, baudrate: int = 9600, channels: int = 24,
                 timeout_s: float = 0.5, min_us: float = 0.0, max_us: float = 3000.0) -> None:
        import serial  # pyserial

        self.port = str(port)
        self.channels = int(channels)
        self.timeout_s = float(timeout_s)
        self.min_us, self.max_us = float(min_us), float(max_us)
        self.baudrate = int(baudrate)
        self._lock = threading.Lock()
        self._closed = False
        self._serial_mod = serial
        self._serial: Any = self._connect()

    def _connect(self) -> Any:
        serial = self._serial_mod
        try:
            return serial.Serial(self.port, baudrate=self.baudrate, timeout=self.timeout_s,
                                 write_timeout=self.timeout_s)
        except Exception as exc:  # noqa: BLE001 - SerialException, OSError, termios.error
            raise DeviceError(self.port, f"cannot open serial port: {exc}") from None

    def _io(self, request: bytes, reply_len: int, what: str) -> bytes:
        with self._lock:
            if self._closed:
                raise DeviceError(self.port, "port is closed")
            if self._serial is None:  # lost earlier (unplugged): try to open it again
                self._serial = self._connect()
            ser = self._serial
            try:
                if reply_len and ser.in_waiting:
                    ser.reset_input_buffer()  # stale bytes of an earlier garbled reply
                ser.write(request)
                ser.flush()
                if not reply_len:
                    return b""
                reply = ser.read(reply_len)
            except Exception as exc:  # noqa: BLE001 - SerialException, OSError, termios.error
                self._serial = None  # reopened by the next command
                try:
                    ser.close()
                except Exception:  # noqa: BLE001 - a vanished port cannot be closed cleanly
                    pass
                raise DeviceError(self.port, f"{what}: serial I/O failed: {exc}") from None
            if len(reply) != reply_len:
                raise DeviceError(self.port, f"{what}: timeout after {self.timeout_s:g} s, "
                                  f"got {len(reply)} of {reply_len} reply bytes "
                                  f"({reply.hex() or 'nothing'})")
            return bytes(reply)

    def set_target_us(self, channel: int, pulse_us: float) -> None:
        ch = self.check_channel(channel)
        q = _quarters(pulse_us, self.port)
        self._io(bytes([0x84, ch, q & 0x7F, (q >> 7) & 0x7F]), 0, f"set target ch {ch}")

    def set_speed(self, channel: int, us_per_s: float | None) -> None:
        ch = self.check_channel(channel)
        units = 0 if not us_per_s else max(1, int(round(float(us_per_s) / 25.0)))
        units = min(units, 2**14 - 1)
        self._io(bytes([0x87, ch, units & 0x7F, (units >> 7) & 0x7F]), 0, f"set speed ch {ch}")

    def get_position_us(self, channel: int) -> float:
        ch = self.check_channel(channel)
        raw = self._io(bytes([0x90, ch]), 2, f"get position ch {ch}")
        us = int.from_bytes(raw, "little") / 4.0
        if not self.min_us <= us <= self.max_us:
            raise DeviceError(self.port, f"get position ch {ch}: garbled reply {raw.hex()} "
                              f"({us:g} µs, outside {self.min_us:g}..{self.max_us:g} µs)")
        return us

    def get_errors(self) -> int:
        raw = self._io(bytes([0xA1]), 2, "get errors")
        bits = int.from_bytes(raw, "little")
        if bits >> 9:
            raise DeviceError(self.port, f"get errors: garbled reply {raw.hex()} (bits "
                              "above 8 are not defined)")
        return bits

    def close(self) -> None:
        with self._lock:
            self._closed = True
            ser, self._serial = self._serial, None
        if ser is not None:
            try:
                ser.close()
            except Exception:  # noqa: BLE001 - a vanished port cannot be closed cleanly
                pass


class SimulatedServoDriver(ServoDriver):
    """An in-memory servo controller with Maestro-like ramping (for the simulated rig).

    Parameters
    ----------
    port : str
        Identifier in messages (default ``"sim"``).
    channels : int
    home_us : float
        Initial output of every channel.
    """

    def __init__(self, port: str = "sim", *, channels: int = 24, home_us: float = 1500.0) -> None:
        self.port = port
        self.channels = int(channels)
        self._lock = threading.Lock()
        now = time.monotonic()
        # per channel: (start_us, target_us, t_start, speed_us_per_s or 0)
        self._ch = [[float(home_us), float(home_us), now, 0.0] for _ in range(self.channels)]

    def _pos(self, ch: int, now: float) -> float:
        start, target, t0, speed = self._ch[ch]
        if not speed:
            return target
        step = speed * (now - t0)
        return target if abs(target - start) <= step else start + math.copysign(step,
                                                                                  target - start)

    def set_target_us(self, channel: int, pulse_us: float) -> None:
        ch = self.check_channel(channel)
        _quarters(pulse_us, self.port)
        with self._lock:
            now = time.monotonic()
            cur = self._pos(ch, now)
            self._ch[ch][:3] = [cur, round(float(pulse_us) * 4) / 4.0, now]

    def set_speed(self, channel: int, us_per_s: float | None) -> None:
        ch = self.check_channel(channel)
        with self._lock:
            now = time.monotonic()
            cur = self._pos(ch, now)
            self._ch[ch][0], self._ch[ch][2] = cur, now
            self._ch[ch][3] = float(us_per_s or 0.0)

    def get_position_us(self, channel: int) -> float:
        ch = self.check_channel(channel)
        with self._lock:
            return self._pos(ch, time.monotonic())

    def get_errors(self) -> int:
        return 0


@dataclass(frozen=True)
class DeviceState:
    """State of one device as read back.

    Attributes
    ----------
    name : str
    kind : {"light", "tilt"}
    value : float
        Light: level 0..1 now output. Tilt: angle now (degrees).
    target : float
        Light: commanded level. Tilt: commanded angle (degrees).
    on : bool
        Light switched on (tilt: always True).
    pulse_us : float
        Pulse width now output.
    error : str or None
        Last error of the device (``None`` when the last command succeeded).
    """

    name: str
    kind: Literal["light", "tilt"]
    value: float
    target: float
    on: bool
    pulse_us: float
    error: str | None = None

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return dict(self.__dict__)


class Device:
    """A light or tilt servo on one channel of a :class:`ServoDriver`."""

    kind: Literal["light", "tilt"] = "light"

    def __init__(self, name: str, driver: ServoDriver, channel: int) -> None:
        self.name = name
        self.driver = driver
        self.channel = driver.check_channel(channel)
        self.error: str | None = None
        self._lock = threading.Lock()

    def _fail(self, message: str) -> DeviceError:
        self.error = f"{self.driver.port}: {self.name}: {message}"
        return DeviceError(self.driver.port, f"{self.name} (channel {self.channel}): {message}")

    def _command(self, pulse_us: float, *, confirm_range: tuple[float, float] | None = None
                 ) -> float:
        """Send a target and confirm it by reading back; returns the read-back pulse."""
        try:
            self.driver.set_target_us(self.channel, pulse_us)
            pos = self.driver.get_position_us(self.channel)
            errors = self.driver.get_errors()
        except DeviceError as exc:
            self.error = str(exc)
            raise
        if errors:
            names = [v for b, v in MAESTRO_ERRORS.items() if errors >> b & 1]
            raise self._fail(f"controller reports errors 0x{errors:04x} ({', '.join(names)})")
        lo, hi = confirm_range if confirm_range is not None else (pulse_us, pulse_us)
        if not min(lo, hi) - 0.5 <= pos <= max(lo, hi) + 0.5:
            raise self._fail(f"commanded {pulse_us:g} µs, read back {pos:g} µs")
        self.error = None
        return pos

    def state(self) -> DeviceState:  # pragma: no cover - overridden
        raise NotImplementedError


class Light(Device):
    """A dimmable light on a PWM channel.

    Parameters
    ----------
    name : str
    driver : ServoDriver
    channel : int
    off_us, full_us : float
        Pulse widths of "off" and "full power" (1100 and 1900 µs: SeaLite-style
        dimming); level ``l`` in (0, 1] is ``off_us + l (full_us - off_us)``.
    """

    kind = "light"

    def __init__(self, name: str, driver: ServoDriver, channel: int, *,
                 off_us: float = LIGHT_OFF_US, full_us: float = LIGHT_FULL_US) -> None:
        super().__init__(name, driver, channel)
        if not off_us < full_us:
            raise DeviceError(name, f"need off_us < full_us, got {off_us!r}, {full_us!r}")
        self.off_us, self.full_us = float(off_us), float(full_us)
        self.level = 1.0  # the dimmer setting used when switched on
        self.on_ = False
        self.driver.set_speed(self.channel, None)

    def _pulse(self, level: float) -> float:
        return self.off_us + level * (self.full_us - self.off_us)

    def set(self, *, on: bool | None = None, level: float | None = None) -> DeviceState:
        """Switch and/or dim; the new pulse is confirmed by read-back.

        Raises
        ------
        DeviceError
            For a level outside [0, 1] or a failed / unconfirmed command.
        """
        with self._lock:
            if level is not None:
                lv = float(level)
                if not 0.0 <= lv <= 1.0 or math.isnan(lv):
                    raise self._fail(f"level {level!r} outside 0..1")
                self.level = lv
            if on is not None:
                self.on_ = bool(on)
            elif level is not None:
                self.on_ = self.level > 0
            self._command(self._pulse(self.level) if self.on_ else self.off_us)
        return self.state()

    def adopt(self) -> DeviceState:
        """Take the switch state and level from the hardware's output (no command sent)."""
        st = self.state()
        if st.pulse_us > self.off_us + 0.5:
            self.on_, self.level = True, st.value
        else:
            self.on_ = False
        return self.state()

    def on(self) -> DeviceState:
        return self.set(on=True)

    def off(self) -> DeviceState:
        return self.set(on=False)

    def dim(self, level: float) -> DeviceState:
        """Set the level (0..1) and switch on (off when 0)."""
        return self.set(level=level)

    def state(self) -> DeviceState:
        """Read back the output; ``value`` is the level now output."""
        try:
            pos = self.driver.get_position_us(self.channel)
        except DeviceError as exc:
            self.error = str(exc)
            raise
        value = min(max((pos - self.off_us) / (self.full_us - self.off_us), 0.0), 1.0)
        return DeviceState(self.name, "light", value, self.level if self.on_ else 0.0,
                           self.on_, pos, self.error)


class TiltServo(Device):
    """A sensor tilt bracket on a servo.

    Parameters
    ----------
    name : str
    driver : ServoDriver
    channel : int
    center_us : float
        Pulse width at 0° (default 1500 µs).
    us_per_deg : float
        Pulse change per degree (default 2000 µs / 270° for a 270° servo over
        500-2500 µs); negative reverses the direction.
    limit_deg : float
        Soft limit: angles beyond ``±limit_deg`` are refused (default 45).
    rate_deg_s : float or None
        Rate limit (degrees per second; ``None``: unlimited), set as the controller's speed.
    sensor : str, optional
        The simulated sensor it tilts (``"camera1"``, ``"sonar"``, ``"all"``).
    """

    kind = "tilt"

    def __init__(self, name: str, driver: ServoDriver, channel: int, *,
                 center_us: float = 1500.0, us_per_deg: float = 2000.0 / 270.0,
                 limit_deg: float = 45.0, rate_deg_s: float | None = 60.0,
                 sensor: str | None = None) -> None:
        super().__init__(name, driver, channel)
        if not 0 < limit_deg <= 90 or not us_per_deg:
            raise DeviceError(name, f"need 0 < limit_deg <= 90 and us_per_deg != 0, got "
                              f"{limit_deg!r}, {us_per_deg!r}")
        if rate_deg_s is not None and rate_deg_s <= 0:
            raise DeviceError(name, f"rate_deg_s must be > 0 or None, got {rate_deg_s!r}")
        self.center_us, self.us_per_deg = float(center_us), float(us_per_deg)
        self.limit_deg = float(limit_deg)
        self.rate_deg_s = rate_deg_s
        self.sensor = sensor
        self.target_deg = 0.0
        self.driver.set_speed(self.channel, None if rate_deg_s is None
                              else abs(rate_deg_s * self.us_per_deg))

    def _pulse(self, deg: float) -> float:
        return self.center_us + deg * self.us_per_deg

    def _deg(self, pulse_us: float) -> float:
        return (pulse_us - self.center_us) / self.us_per_deg

    def set_deg(self, angle_deg: float, *, wait: bool = False, timeout_s: float | None = None
                ) -> DeviceState:
        """Tilt to ``angle_deg``; confirmed by reading back a position on the way.

        Parameters
        ----------
        angle_deg : float
            Within ``±limit_deg``.
        wait : bool
            Block until the servo output reaches the target (rate limit permitting).
        timeout_s : float, optional
            For ``wait``: default the ramp time plus 1 s.

        Raises
        ------
        DeviceError
            Beyond the soft limits (the message quotes the value and the limits), or a
            failed / unconfirmed command, or (``wait``) the target not reached in time.
        """
        a = float(angle_deg)
        if math.isnan(a) or abs(a) > self.limit_deg + 1e-9:
            raise self._fail(f"tilt {angle_deg!r} deg beyond the soft limits "
                             f"±{self.limit_deg:g} deg")
        with self._lock:
            try:
                before = self.driver.get_position_us(self.channel)
            except DeviceError as exc:
                self.error = str(exc)
                raise
            target = self._pulse(a)
            self._command(target, confirm_range=(before, target))
            self.target_deg = a
        if wait:
            ramp = abs(a - self._deg(before)) / self.rate_deg_s if self.rate_deg_s else 0.0
            deadline = time.monotonic() + (timeout_s if timeout_s is not None else ramp + 1.0)
            while True:
                pos = self.driver.get_position_us(self.channel)
                if abs(pos - target) <= 0.5:
                    break
                if time.monotonic() > deadline:
                    raise self._fail(f"did not reach {a:g} deg in time (at {self._deg(pos):.2f})")
                time.sleep(0.02)
        return self.state()

    def adopt(self) -> DeviceState:
        """Take the target from the servo's present output (no command sent)."""
        pos = self.driver.get_position_us(self.channel)
        self.target_deg = min(max(self._deg(pos), -self.limit_deg), self.limit_deg)
        return self.state()

    def nudge(self, delta_deg: float) -> DeviceState:
        """Tilt by ``delta_deg`` from the current target, clamped to the soft limits."""
        a = min(max(self.target_deg + float(delta_deg), -self.limit_deg), self.limit_deg)
        return self.set_deg(a)

    def centre(self, *, wait: bool = False) -> DeviceState:
        """Tilt to 0°."""
        return self.set_deg(0.0, wait=wait)

    center = centre

    def state(self) -> DeviceState:
        try:
            pos = self.driver.get_position_us(self.channel)
        except DeviceError as exc:
            self.error = str(exc)
            raise
        return DeviceState(self.name, "tilt", self._deg(pos), self.target_deg, True, pos,
                           self.error)
