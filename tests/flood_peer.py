"""A separate Zenoh peer that floods a session's joystick key (the service flood test).

``python tests/flood_peer.py SESSION ENDPOINT SECONDS``: connects to ENDPOINT (peer
mode, no scouting), waits until a subscriber matches the joystick key, then puts
well-formed joystick samples numbered 1, 2, 3 ... as fast as it can for SECONDS
(congestion control BLOCK: nothing is dropped on this side), waits until the service
answered a query sent after them, and prints ``sent N`` on stdout."""

from __future__ import annotations

import sys
import time

import zenoh

from bridges.keys import Keys
from bridges.net import open_session


def main() -> int:
    session, endpoint, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
    zs = open_session(connect=[endpoint])
    pub = zs.declare_publisher(Keys(session).joystick, congestion_control=zenoh.CongestionControl.BLOCK)
    while not pub.matching_status.matching:  # the service's subscriber is known here
        time.sleep(0.01)
    n = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for _ in range(100):
            n += 1
            # The canonical encoding of a JoystickSample, written out (fast enough to flood).
            pub.put(b'{"axes":[0.1,0.0],"buttons":[0,0,0],"n":%d,"t_ns":"%d","v":1}' % (n, time.time_ns()))
    # Zenoh keeps a link's messages in order: once the service answers a query sent after
    # the flood, every sample before it reached the service (none is left in a buffer).
    answered = False
    while not answered:
        answered = any(r.ok is not None for r in zs.get(Keys(session).state, timeout=60.0))
    print(f"sent {n}", flush=True)
    pub.undeclare()
    zs.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
