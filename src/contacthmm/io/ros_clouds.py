"""``sensor_msgs/PointCloud2`` messages as numpy point arrays.

The layout is what the message declares: ``fields`` (name, byte offset, datatype, count),
``point_step`` bytes per point, ``row_step`` bytes per row (rows may be padded),
``is_bigendian``; ``height`` rows of ``width`` points.  ``x``, ``y`` and ``z`` may have any of
the eight PointField datatypes; they are read from their offsets with numpy and widened to
float64 as they are (no unit is implied).  An organised cloud (``height > 1``) keeps its grid,
(height, width, 3); an unorganised one is (width, 3).  NaN coordinates are what the sensor
sends for a pixel without a return: they stay NaN, and the tactile features ignore them
(``contacthmm.tactile.cloud_features``), so every point keeps its index for the comparison
with the reference.
"""

from __future__ import annotations

import numpy as np

from contacthmm.errors import DataError

__all__ = ["POINT_FIELD_TYPES", "cloud_points"]

#: PointField datatype code -> numpy type (sensor_msgs/PointField constants INT8 .. FLOAT64).
POINT_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def cloud_points(msg, where: str) -> np.ndarray:
    """The x, y, z of every point of a PointCloud2 message.

    Parameters
    ----------
    msg : sensor_msgs/PointCloud2 (as rosbags or mcap_ros2 decode it)
    where : str
        Bag and topic, for messages.

    Returns
    -------
    ndarray of float64, shape (height, width, 3) when height > 1, else (width, 3)
    """
    fields = {f.name: f for f in msg.fields}
    missing = [k for k in "xyz" if k not in fields]
    if missing:
        raise DataError(f"{where}: the PointCloud2 has no field {missing[0]!r} (its fields are "
                        f"{sorted(fields)}); a tactile cloud needs x, y and z")
    h, w = int(msg.height), int(msg.width)
    step, row = int(msg.point_step), int(msg.row_step)
    order = ">" if msg.is_bigendian else "<"
    cols = {}
    for k in "xyz":
        f = fields[k]
        code = POINT_FIELD_TYPES.get(int(f.datatype))
        if code is None:
            raise DataError(f"{where}: field {k!r} has the datatype {f.datatype}, which is not a PointField type "
                            "(1..8); the recording is broken")
        if int(f.count) != 1:
            raise DataError(f"{where}: field {k!r} has count {f.count}; a coordinate is one value per point")
        size = np.dtype(code).itemsize
        if int(f.offset) + size > step:
            raise DataError(f"{where}: field {k!r} at offset {f.offset} ({size} bytes) does not fit the point_step "
                            f"of {step} bytes; the recording is broken")
        cols[k] = (order + code, int(f.offset))
    data = msg.data
    buf = np.frombuffer(data if isinstance(data, (bytes, bytearray, memoryview)) else np.asarray(data, np.uint8),
                        dtype=np.uint8)
    if row < w * step or buf.size < h * row:
        raise DataError(f"{where}: the cloud declares {h} x {w} points of {step} bytes (rows of {row} bytes) but "
                        f"holds {buf.size} bytes; the recording is broken")
    dtype = np.dtype({"names": list("xyz"), "formats": [cols[k][0] for k in "xyz"],
                      "offsets": [cols[k][1] for k in "xyz"], "itemsize": step})
    rows = buf[: h * row].reshape(h, row)[:, : w * step]
    pts = np.ascontiguousarray(rows).view(dtype).reshape(h, w)
    out = np.stack([pts[k].astype(np.float64) for k in "xyz"], axis=-1)
    return out if h > 1 else out[0]
