"""Record real gpsd traffic for the hardware shell's tests: ``python -m tests.hardware.record_gpsd OUT``.

Starts Debian's gpsd (``-N -n -b`` on a free 127.0.0.1 port, its control socket in a
temporary directory) reading a pty, writes NMEA sentences into the pty (good fixes with
GGA, GSA, GSV and RMC; then fixes lost: GGA quality 0 and RMC status V; then fixes
again) and writes every line gpsd sends a watching client to OUT, as it came. The
recording in tests/data/hardware/gpsd.jsonl was made with gpsd 3.22 this way.
"""

from __future__ import annotations

import os
import pty
import socket
import subprocess
import sys
import tempfile
import time
import tty
from pathlib import Path

from auvfleet.world.hil.nmea import fix_sentences, sentence


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sky() -> bytes:
    return (sentence("GPGSA,A,3,01,03,07,08,11,14,17,22,28,,,,1.6,0.9,1.3")
            + sentence("GPGSV,2,1,08,01,40,083,46,03,25,201,41,07,70,310,44,08,12,045,38")
            + sentence("GPGSV,2,2,08,11,33,150,42,14,55,260,45,17,08,330,35,22,61,020,47"))


def _lost(t: float) -> bytes:
    hhmmss = time.strftime("%H%M%S", time.gmtime(t)) + ".00"
    ddmmyy = time.strftime("%d%m%y", time.gmtime(t))
    return sentence(f"GPGGA,{hhmmss},,,,,0,00,99.9,,M,,M,,") + sentence(f"GPRMC,{hhmmss},V,,,,,,,{ddmmyy},,,N")


def main(out: Path) -> None:
    master, slave = pty.openpty()
    tty.setraw(slave)
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        gpsd = subprocess.Popen(["gpsd", "-N", "-n", "-b", "-S", str(port), "-F", f"{tmp}/gpsd.sock", os.ttyname(slave)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            for _ in range(100):
                try:
                    conn = socket.create_connection(("127.0.0.1", port), timeout=0.1)
                    break
                except OSError:
                    time.sleep(0.05)
            conn.sendall(b'?WATCH={"enable":true,"json":true};\n')
            conn.settimeout(0.1)
            got = b""
            lat, lon = 43.295, 5.372  # off Marseille
            for i in range(9):
                t = time.time()
                if 3 <= i < 5:
                    os.write(master, _lost(t))
                else:
                    os.write(master, fix_sentences(t=t, lat=lat + i * 1e-5, lon=lon + i * 2e-5) + _sky())
                end = time.monotonic() + 1.0
                while time.monotonic() < end:
                    try:
                        got += conn.recv(65536)
                    except socket.timeout:
                        pass
            conn.close()
        finally:
            gpsd.terminate()
            gpsd.wait(timeout=10)
    out.write_bytes(got)


if __name__ == "__main__":
    main(Path(sys.argv[1]))
