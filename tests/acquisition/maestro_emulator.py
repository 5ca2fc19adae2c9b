"""A small Pololu Maestro emulator on the master side of a pseudo-terminal (tests only).

It speaks the compact protocol (Set Target 0x84, Set Speed 0x87, Get Position 0x90,
Get Errors 0xA1) with Maestro-like ramping, and can misbehave on purpose:
``mode = "garble"`` answers Get Position with an impossible value, ``"short"`` answers
with one byte only, ``"silent"`` does not answer, ``"disconnect"`` closes the port when
the next Get Position request arrives (the controller unplugged mid-command).
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty


class MaestroEmulator:
    def __init__(self, channels: int = 24) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.port = os.ttyname(self.slave)
        self.channels = channels
        now = time.monotonic()
        # per channel: start position, target, t0, speed (quarter-us per 10 ms; 0 = none)
        self.ch = [[6000, 6000, now, 0] for _ in range(channels)]
        self.mode = "ok"
        self.requests: list[bytes] = []
        self.errors = 0
        self._stop = threading.Event()
        self._buf = b""
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def position(self, c: int) -> int:
        start, target, t0, speed = self.ch[c]
        if not speed:
            return target
        step = speed * (time.monotonic() - t0) / 0.01
        if abs(target - start) <= step:
            return target
        return int(start + step * (1 if target > start else -1))

    def _reply(self, data: bytes) -> None:
        os.write(self.master, data)

    def _handle(self) -> None:
        while self._buf:
            cmd = self._buf[0]
            need = {0x84: 4, 0x87: 4, 0x89: 4, 0x90: 2, 0x93: 1, 0xA1: 1, 0xA2: 1}.get(cmd)
            if need is None:
                self._buf = self._buf[1:]
                self.errors |= 1 << 4  # protocol error
                continue
            if len(self._buf) < need:
                return
            req, self._buf = self._buf[:need], self._buf[need:]
            self.requests.append(req)
            if cmd in (0x84, 0x87):
                c = req[1]
                value = req[2] | (req[3] << 7)
                pos = self.position(c)
                if cmd == 0x84:
                    self.ch[c][:3] = [pos, value, time.monotonic()]
                else:
                    self.ch[c][0], self.ch[c][2], self.ch[c][3] = pos, time.monotonic(), value
            elif cmd == 0x90:
                if self.mode == "disconnect":
                    os.close(self.master)
                    self.master = -1
                    self._stop.set()
                    return
                if self.mode == "silent":
                    continue
                if self.mode == "garble":
                    self._reply(b"\xff\xff")
                    continue
                v = self.position(req[1])
                out = bytes([v & 0xFF, v >> 8])
                self._reply(out[:1] if self.mode == "short" else out)
            elif cmd == 0xA1:
                e, self.errors = self.errors, 0
                self._reply(bytes([e & 0xFF, e >> 8]))

    def _run(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self.master], [], [], 0.05)
            if not r:
                continue
            try:
                data = os.read(self.master, 256)
            except OSError:
                return
            if not data:
                return
            self._buf += data
            self._handle()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for fd in (self.master, self.slave):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self.slave = -1
