"""ROS bag import: time and peak memory of ``read_rosbag`` on ROS 2 sqlite3 bags of 30,000 and
300,000 messages.

The script writes the bags with rosbags' writer into a temporary folder: a third each of
``/joint_states`` (7 joints, by name), ``/wrench`` (WrenchStamped) and ``/tf`` (one
TransformStamped) at 1 kHz, then reads each in a fresh process with a map of 3 states (a joint
by name, a force, the hand's x selected by frame) and 1 command, and reports the wall time
and the peak resident memory above the process's memory after the imports (``ru_maxrss``).
The reader streams the messages, so the memory grows with the output columns only (a few
numbers per message), not with the messages.

Run:  python benchmarks/bench_rosbag.py [--messages 300000] [--json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

MAP = {
    "state": {"q1": "/joint_states.position[name=panda_joint1]", "fz": "/wrench.wrench.force.z",
              "hand": "/tf.transforms[child_frame_id=hand].transform.translation.x"},
    "command": {"q2": "/joint_states.position[name=panda_joint2]"},
    "source": {"clock": "/joint_states"},
}

CHILD = r"""
import json, resource, sys, time
from contacthmm.io import read_rosbag
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t = time.perf_counter()
data = read_rosbag(sys.argv[1], json.loads(sys.argv[2]))
s = time.perf_counter() - t
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"seconds": s, "mib": (peak - base) / 1024, "steps": sum(t.n_steps for t in data)}))
"""


def write_bag(path: Path, messages: int) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    n = messages // 3
    names = [f"panda_joint{i}" for i in range(1, 8)]
    with Writer(path, version=9) as w:
        cj = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=ts)
        cw = w.add_connection("/wrench", "geometry_msgs/msg/WrenchStamped", typestore=ts)
        ct = w.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=ts)
        for k in range(n):
            ns = k * 1_000_000
            head = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9,
                                                                                 nanosec=ns % 10**9), frame_id="")
            q = np.full(7, k * 1e-3)
            js = T["sensor_msgs/msg/JointState"](header=head, name=names, position=q, velocity=np.zeros(0),
                                                 effort=np.zeros(0))
            v3 = T["geometry_msgs/msg/Vector3"]
            wr = T["geometry_msgs/msg/WrenchStamped"](header=head, wrench=T["geometry_msgs/msg/Wrench"](
                force=v3(x=0.0, y=0.0, z=float(k)), torque=v3(x=0.0, y=0.0, z=0.0)))
            tr = T["geometry_msgs/msg/TransformStamped"](
                header=head, child_frame_id="hand", transform=T["geometry_msgs/msg/Transform"](
                    translation=v3(x=k * 1e-3, y=0.0, z=0.0),
                    rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
            w.write(cj, ns, ts.serialize_cdr(js, "sensor_msgs/msg/JointState"))
            w.write(cw, ns + 1, ts.serialize_cdr(wr, "geometry_msgs/msg/WrenchStamped"))
            w.write(ct, ns + 2, ts.serialize_cdr(T["tf2_msgs/msg/TFMessage"](transforms=[tr]),
                                                 "tf2_msgs/msg/TFMessage"))


def measure(bag: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(bag), json.dumps(MAP)], check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=300_000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    figures = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in (args.messages // 10, args.messages):
            bag = Path(tmp) / f"bag{n}"
            write_bag(bag, n)
            r = measure(bag)
            print(f"{n:>8} messages: {r['seconds']:.1f} s, peak memory {r['mib']:.1f} MiB above the start, "
                  f"{r['steps']} steps")
            figures[f"read_seconds_{n}_messages"] = round(r["seconds"], 2)
            figures[f"peak_memory_mib_above_start_{n}_messages"] = round(r["mib"], 1)
    if args.json:
        sys.path.insert(0, str(Path(__file__).parent))
        from _results import write_results

        write_results(__file__, figures)


if __name__ == "__main__":
    main()
