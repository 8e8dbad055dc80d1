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

from contacthmm.data.guard import check_size, guarded, integer
from contacthmm.errors import DataError

__all__ = ["POINT_FIELD_TYPES", "cloud_points"]

#: PointField datatype code -> numpy type (sensor_msgs/PointField constants INT8 .. FLOAT64).
POINT_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}

#: The largest value of the message's uint32 sizes (height, width, point_step, row_step, offset, count).
UINT32_MAX = 2**32 - 1


def cloud_points(msg, where: str) -> np.ndarray:
    """The x, y, z of every point of a PointCloud2 message.

    The declared layout is checked before anything is allocated (:mod:`contacthmm.data.guard`):
    whole, non-negative sizes; ``height * row_step`` bytes within the buffer and within
    :data:`~contacthmm.data.guard.MAX_ARRAY_BYTES`; rows of at least ``width * point_step``
    bytes; each coordinate field a PointField datatype, one value, inside the point.

    Parameters
    ----------
    msg : sensor_msgs/PointCloud2 (as rosbags or mcap_ros2 decode it)
    where : str
        Bag and topic, for messages.

    Returns
    -------
    ndarray of float64, shape (height, width, 3) when height > 1, else (width, 3)

    Raises
    ------
    DataError
        ``"cannot read <bag>: <topic>: <field>: <found>; expected <what>"`` for a layout that does
        not fit its buffer, a missing or malformed coordinate field, an empty cloud.
    """
    with guarded(where, "a sensor_msgs/PointCloud2 message") as r:
        r.at("PointCloud2 fields", "fields x, y and z (a tactile cloud needs them)")
        fields = {}
        for f in msg.fields:
            fields.setdefault(str(f.name), f)  # a repeated name: the first, as the ROS point-cloud iterators do
        missing = [k for k in "xyz" if k not in fields]
        if missing:
            raise DataError(f"{where}: the PointCloud2 has no field {missing[0]!r} (its fields are "
                            f"{sorted(fields)}); a tactile cloud needs x, y and z")
        dims = {}
        for k in ("height", "width", "point_step", "row_step"):
            dims[k] = integer(r.at(f"PointCloud2 {k}"), getattr(msg, k), k, 0, UINT32_MAX)
        h, w, step, row = dims["height"], dims["width"], dims["point_step"], dims["row_step"]
        if h * w == 0:
            raise r.at("PointCloud2 height x width").error(f"{h} x {w} points (an empty cloud)",
                                                           "at least one point per tactile reading")
        order = ">" if bool(msg.is_bigendian) else "<"
        cols = {}
        for k in "xyz":
            f = fields[k]
            datatype = integer(r.at(f"PointCloud2 field {k!r} datatype"), f.datatype, "datatype", 0, 255)
            code = POINT_FIELD_TYPES.get(datatype)
            if code is None:
                raise DataError(f"{where}: field {k!r} has the datatype {datatype}, which is not a PointField type "
                                "(1..8); the recording is broken")
            count = integer(r.at(f"PointCloud2 field {k!r} count"), f.count, "count", 0, UINT32_MAX)
            if count != 1:
                raise DataError(f"{where}: field {k!r} has count {count}; a coordinate is one value per point")
            offset = integer(r.at(f"PointCloud2 field {k!r} offset"), f.offset, "offset", 0, UINT32_MAX)
            size = np.dtype(code).itemsize
            if offset + size > step:
                raise DataError(f"{where}: field {k!r} at offset {offset} ({size} bytes) does not fit the point_step "
                                f"of {step} bytes; the recording is broken")
            cols[k] = (order + code, offset)
        r.at("PointCloud2 data", "a byte buffer (uint8[])")
        data = msg.data
        buf = np.frombuffer(data if isinstance(data, (bytes, bytearray, memoryview)) else
                            np.asarray(data, np.uint8), dtype=np.uint8)
        if row < w * step or buf.size < h * row:
            raise DataError(f"{where}: the cloud declares {h} x {w} points of {step} bytes (rows of {row} bytes) "
                            f"but holds {buf.size} bytes; the recording is broken")
        check_size(r.at("PointCloud2 height x row_step"), (h, row), 1, buf.size)
        check_size(r.at("PointCloud2 points"), (h, w, 3), 8)  # the float64 result
        dtype = np.dtype({"names": list("xyz"), "formats": [cols[k][0] for k in "xyz"],
                          "offsets": [cols[k][1] for k in "xyz"], "itemsize": step})
        rows = buf[: h * row].reshape(h, row)[:, : w * step]
        pts = np.ascontiguousarray(rows).view(dtype).reshape(h, w)
        out = np.stack([pts[k].astype(np.float64) for k in "xyz"], axis=-1)
        return out if h > 1 else out[0]
