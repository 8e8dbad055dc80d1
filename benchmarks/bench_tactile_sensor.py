"""Time one simulated tactile reading (and its featurisation) for typical LfD scenes.

Run: ``python benchmarks/bench_tactile_sensor.py``; prints the median milliseconds per frame.
"""

from __future__ import annotations

import time

import numpy as np

from contacthmm.tactile import (
    BentTube,
    Box,
    Capsule,
    Plane,
    SoftTactileSensor,
    extract_features,
    palm_down_pose,
)


def _time(fn, repeats: int) -> float:
    """Median wall time of one call (ms); the median shrugs off other processes' bursts."""
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def main(repeats: int = 50) -> None:
    sensor = SoftTactileSensor(seed=0)
    reference = sensor.reference()
    table = Plane([0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    # A 0.5-inch pipe bent along a 3-D curve, sampled every ~5 mm over 0.6 m.
    s = np.linspace(-0.3, 0.3, 121)
    tube = BentTube(np.stack([0.05 * np.sin(6 * s), s, 0.00635 + 0.02 * s**2], axis=1), 0.00635)
    capsule = Capsule([-0.02, 0.0, 0.01], [0.02, 0.0, 0.01], 0.01)
    prism = Box([0.0, 0.0, 0.01], [0.0375, 0.005, 0.01], np.eye(3))
    scenes = {
        "table only (flat press, 8 mm)": ([table], 0.042),
        "table + capsule (pressed 6 mm)": ([table, capsule], 0.064),
        "table + box prism (pressed 6 mm)": ([table, prism], 0.064),
        "table + bent tube, 121 points (pressed 5 mm)": ([table, tube], 0.0577),
        "nothing in reach (free air)": ([table], 0.2),
    }
    print(f"{sensor!r}: {sensor._rays.shape[0]} valid rays of {np.prod(sensor.shape)} pixels")
    for name, (objects, height) in scenes.items():
        pose = palm_down_pose([0.0, 0.0, height])
        ms_read = _time(lambda: sensor.read(objects, pose), repeats)
        cloud = sensor.read(objects, pose)
        ms_feat = _time(lambda: extract_features(cloud, reference, camera_pose=pose), repeats)
        n = extract_features(cloud, reference, camera_pose=pose).n_deformed
        print(f"{name:48s} read {ms_read:6.2f} ms   features {ms_feat:6.2f} ms   ({n} deformed points)")


if __name__ == "__main__":
    main()
