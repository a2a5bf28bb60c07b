"""Send NVMP network frames of a gentle sine to a platform in the "network" machine state.

Each datagram is one 32-byte frame (nvmp/formats/net_frames.py documents it byte by byte): magic "NVMP",
a uint32 sequence number, six float32 DOFs in NVMP's order roll, pitch, yaw (rad), heave, surge,
sway (m), heave from the settled pose. The platform follows the frames within its limits.

Run: python examples/send_network_frames.py PORT [--host 127.0.0.1] [--seconds 10] [--rate 60]
"""

import argparse
import math
import socket
import time

from nvmp import default_platform
from nvmp.formats.net_frames import encode_frame

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("port", type=int)
parser.add_argument("--host", default="127.0.0.1")
parser.add_argument("--seconds", type=float, default=10.0)
parser.add_argument("--rate", type=float, default=60.0)
args = parser.parse_args()

neutral = default_platform().neutral
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
start = time.monotonic()
frames = 0
while (t := time.monotonic() - start) < args.seconds:
    pose = neutral.copy()
    pose[0] = 0.10 * math.sin(2 * math.pi * 0.25 * t)  # roll, 0.25 Hz
    pose[1] = 0.05 * math.sin(2 * math.pi * 0.5 * t)  # pitch, 0.5 Hz
    pose[3] += 0.03 * math.sin(2 * math.pi * 0.2 * t)  # heave about neutral
    sock.sendto(encode_frame(frames, pose), (args.host, args.port))
    frames += 1
    time.sleep(max(0.0, start + frames / args.rate - time.monotonic()))
print(f"sent {frames} frames to {args.host}:{args.port} in {args.seconds:g} s")
