"""
A JointState flood: publish as fast as rclpy can, one message in ten bad.

Run as a program (its own process, its own rclpy), by the overload test and
``benchmarks/bench_overload.py``::

    python test/flood.py --topic /x/joint_states --seconds 60     # or --count N
    python test/flood.py --topic /x/joint_states --seconds 60 --rate 25000   # paced

It waits for a subscriber, then publishes pre-serialized messages of the
PRR's joints (the stamps patched in, 1 ms apart, so that they increase), every
tenth one bad (alternately a NaN position and a missing position), prints
``ready`` when the subscriber is matched and, at the end, one JSON line:
``{"sent": N, "bad": B, "seconds": S}``.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import time

NAMES = ['joint1', 'joint2', 'joint3']
#: Distinct good messages cycled through (their positions follow sines).
DISTINCT = 1000
T0_NS = 1_700_000_000_000_000_000
STEP_NS = 1_000_000


def messages() -> tuple[list[bytearray], list[bytearray]]:
    """Return the serialized good messages and two bad ones (stamps at bytes 4-11)."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    def serialized(position: list[float], velocity: list[float]) -> bytearray:
        return bytearray(serialize_message(JointState(name=NAMES, position=position,
                                                      velocity=velocity)))

    good = []
    for k in range(DISTINCT):
        t = k * STEP_NS * 1e-9
        good.append(serialized([math.sin(t), math.cos(2 * t), math.sin(3 * t)],
                               [math.cos(t), -2 * math.sin(2 * t), 3 * math.cos(3 * t)]))
    bad = [serialized([math.nan, 0.0, 0.0], [0.0, 0.0, 0.0]),
           serialized([0.0, 0.0], [0.0, 0.0, 0.0])]
    return good, bad


def main(argv: list[str] | None = None) -> int:
    """Flood the topic; print the JSON summary line."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--topic', default='joint_states')
    parser.add_argument('--seconds', type=float, default=0.0, help='flood duration (or --count)')
    parser.add_argument('--count', type=int, default=0, help='messages to send (or --seconds)')
    parser.add_argument('--depth', type=int, default=1000, help='publisher history depth')
    parser.add_argument('--rate', type=float, default=0.0,
                        help='messages per second at most (default: as fast as it can)')
    args = parser.parse_args(argv)
    import rclpy
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    good, bad = messages()
    rclpy.init()
    node = rclpy.create_node('flood')
    publisher = node.create_publisher(JointState, args.topic, QoSProfile(depth=args.depth))
    deadline = time.monotonic() + 60.0
    while publisher.get_subscription_count() < 1:
        if time.monotonic() > deadline:
            raise SystemExit('flood: no subscriber')
        time.sleep(0.01)
    time.sleep(0.5)   # the subscriber's side of discovery
    print('ready', flush=True)
    pack, publish = struct.pack_into, publisher.publish
    sent = bad_sent = 0
    start = time.monotonic()
    end = start + args.seconds if args.seconds else math.inf
    limit = args.count or sys.maxsize
    while sent < limit:
        if sent % 64 == 0:
            now = time.monotonic()
            if now >= end:
                break
            if args.rate and sent > (now - start) * args.rate:   # ahead: wait for the pace
                time.sleep(sent / args.rate - (now - start))
        stamp = T0_NS + sent * STEP_NS
        if sent % 10 == 9:
            data = bad[bad_sent % 2]
            bad_sent += 1
        else:
            data = good[sent % DISTINCT]
        pack('<iI', data, 4, stamp // 1_000_000_000, stamp % 1_000_000_000)
        publish(bytes(data))
        sent += 1
    seconds = time.monotonic() - start
    print(json.dumps({'sent': sent, 'bad': bad_sent, 'seconds': seconds}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
