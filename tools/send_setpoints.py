"""Reference sender of the UDP setpoint stream (docs/protocol.md): a heave sine about home.

python tools/send_setpoints.py [HOST] [PORT] [SECONDS] [KEYFILE]   (stdlib only: copy it to
the host). With KEYFILE (the hex key of the rig file's stream.key_file) every frame carries
its HMAC-SHA256 tag.
"""

import hashlib
import hmac
import math
import socket
import struct
import sys
import time
import zlib
from pathlib import Path

host, port = (sys.argv[1:2] or ["127.0.0.1"])[0], int((sys.argv[2:3] or ["7410"])[0])
seconds, rate_hz = float((sys.argv[3:4] or ["10"])[0]), 250.0
home = (0.0, 0.0, 1.0, 0.0, 0.0, 0.0)  # config/sim.yaml's geometry.home: edit for your rig
key = bytes.fromhex(Path(sys.argv[4]).read_text().strip()) if sys.argv[4:5] else None
sock, t0 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), time.monotonic()
for seq in range(int(seconds * rate_hz)):
    t = seq / rate_hz
    pose = (*home[:2], home[2] + 0.01 * math.sin(math.pi * t) ** 2, *home[3:])  # 0→10 mm→0
    # host_time_s: the send time on a steady clock (used for staleness, never for speed)
    body = struct.pack("<4sHHQd6d", b"SWSP", 1, 1 if key else 0, seq, time.monotonic(), *pose)
    frame = body + struct.pack("<I", zlib.crc32(body))
    if key:
        frame += hmac.digest(key, frame, hashlib.sha256)
    sock.sendto(frame, (host, port))
    time.sleep(max(0.0, t0 + (seq + 1) / rate_hz - time.monotonic()))
