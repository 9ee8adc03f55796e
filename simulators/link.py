"""The simulated dome's serial line: a pseudo-terminal served by the firmware, with line noise.

The host opens `PtyLink.port` (or the symlink given as `link_path`) with pyserial
exactly as it would open `/dev/ttyUSB0`. The link keeps the slave end open
itself, so hosts can come and go (a killed capture, a resumed one) without
the firmware seeing an end of file.
"""

import os
import select
import threading
import tty
from dataclasses import dataclass

import numpy as np

from acquisition.protocol import LineReader
from btfcore.errors import InputError

__all__ = ["LinkFaults", "PtyLink"]

_POLL_S = 0.005


@dataclass
class LinkFaults:
    """Line noise: each frame (either direction) is garbled with probability `garble` (one byte
    changed) and each device frame is lost with probability `drop`."""

    garble: float = 0.0
    drop: float = 0.0
    seed: int = 0


class PtyLink:
    """Run `firmware` on a new pseudo-terminal in a background thread (`start`/`stop`, or `with`).

    `firmware` is a `simulators.firmware.Firmware` or a `simulators.native.NativeFirmware`: lines from
    the host go to its `handle`, and its `tick` is called whenever one of its `filenos` is ready (and at
    least every 5 ms); `stop` closes it."""

    def __init__(self, firmware, link_path=None, faults=None):
        self.firmware = firmware
        self.faults = faults or LinkFaults()
        self._rng = np.random.default_rng(self.faults.seed)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        tty.setraw(self._master)
        self.port = os.ttyname(self._slave)
        self.link_path = None
        if link_path is not None:
            if os.path.lexists(link_path):
                raise InputError(f"{link_path} already exists; choose another --link path or remove it")
            os.symlink(self.port, link_path)
            self.link_path = link_path
        self.frames_garbled = self.frames_dropped = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="simulated-dome", daemon=True)

    def start(self):
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        self.firmware.close()
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.link_path is not None and os.path.islink(self.link_path):
            os.unlink(self.link_path)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def serve_forever(self):
        """Serve in the calling thread until `stop()` is called from elsewhere (or KeyboardInterrupt)."""
        self._serve()

    def _serve(self):
        reader = LineReader()
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master, *self.firmware.filenos()], [], [], _POLL_S)
            if self._master in ready:
                try:
                    data = os.read(self._master, 4096)
                except OSError:
                    continue
                for line in reader.feed(data):
                    for frame in self.firmware.handle(self._noisy(line)):
                        self._send(frame)
            for frame in self.firmware.tick():
                self._send(frame)

    def _noisy(self, data):
        if self.faults.garble and self._rng.random() < self.faults.garble:
            self.frames_garbled += 1
            data = bytearray(data)
            i = int(self._rng.integers(len(data))) if data else 0
            if data:
                data[i] = (data[i] - 32 + 1 + int(self._rng.integers(90))) % 95 + 32  # never the same byte
            return bytes(data)
        return data

    def _send(self, frame):
        if self.faults.drop and self._rng.random() < self.faults.drop:
            self.frames_dropped += 1
            return
        payload = self._noisy(frame[:-1]) + b"\n"
        os.write(self._master, payload)
