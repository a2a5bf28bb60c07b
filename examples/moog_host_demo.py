"""NVMP as host of a Moog 6DOF2000E, here NVMP's own virtual base, both on loopback UDP.

The virtual base listens like a 6DOF2000E (short engage delay); the host arms, engages, ramps to a
sine and streams it at 60 Hz, then parks. Point `UdpSender` at a real base only with care: the
host's safety gate keeps every pose inside this platform model's limits, not the hardware's.

Run: python examples/moog_host_demo.py [--seconds 4]
"""

import argparse
import math
import threading
import time

from nvmp import default_platform
from nvmp.formats import moog_interface as mi
from nvmp.io.udp import UdpEndpoint, UdpSender
from nvmp.sim.moog_base import VirtualMoogBase
from nvmp.sim.moog_host import MoogHost

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--seconds", type=float, default=4.0, help="how long to stream before parking")
args = parser.parse_args()

platform = default_platform()
base = VirtualMoogBase(platform, engage_delay=1.0)
lock = threading.Lock()


def handle(data, address):
    with lock:  # the base is shared by the listener thread and this loop
        return base.receive(data, time.monotonic())


host = MoogHost(platform)
with UdpEndpoint(handle, name="virtual base") as endpoint, UdpSender(*endpoint.address) as link:
    print(f"virtual 6DOF2000E on udp://{endpoint.address[0]}:{endpoint.address[1]}")
    host.arm()
    start = time.monotonic()
    frame, last = 0, None
    while host.armed:
        now = time.monotonic()
        with lock:
            base.update(now)  # the base moves its own model of the platform
        replies = link.receive()
        reply = mi.decode_reply(replies[-1]) if replies else None
        desired = platform.neutral.copy()
        desired[0] = 0.1 * math.sin(2 * math.pi * 0.3 * (now - start))
        if host.phase == "streaming" and now - start > args.seconds + 2.0:
            host.park()
        command = host.step(now, desired, reply)
        if command is not None:
            link.send(command)
        if (host.phase, base.state_name) != last:
            last = (host.phase, base.state_name)
            print(f"{now - start:6.2f} s  host {host.phase:<10} base {base.state_name:<8} roll {base.pose[0]:+.3f}")
        frame += 1
        time.sleep(max(0.0, start + frame / 60 - time.monotonic()))
    print("host counters:", host.counters)
    print("listener:", {k: v for k, v in endpoint.stats().items() if k in ("received", "replies", "packets_per_s")})
