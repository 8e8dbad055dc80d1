"""Tactile recordings from ROS bags: PointCloud2 decoded from the declared layout, features equal to
extract_features with the /tf pose, outputs on the cloud clock; bags written by mcap +
mcap-ros2-support and by rosbags (ROS 1, ROS 2 sqlite3)."""

import numpy as np
import pytest

from contacthmm.errors import DataError
from contacthmm.tactile.cloud_features import extract_features
from tests.io._ros_writers import MS, header, transform, write_mcap, write_ros1, write_ros2

H, W = 6, 8
CODES = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}


def membrane(k: int) -> np.ndarray:
    """(H, W, 3) reading k: a flat membrane 5 cm in front of the camera, pressed in by a 6 mm bump
    that walks along x from frame 2 on; two pixels without a return (NaN)."""
    y, x = np.mgrid[0:H, 0:W] * 0.004
    z = np.full((H, W), 0.05)
    if k >= 2:
        z -= 0.006 * np.exp(-((x - 0.004 * (k - 2)) ** 2 + (y - 0.01) ** 2) / 2e-5)
    pts = np.stack([x, y, z], axis=-1)
    pts[0, 0] = np.nan
    pts[H - 1, 3] = np.nan
    return pts


def cloud_msg(pts: np.ndarray, ns: int, *, code="f4", big=False, pad_point=4, pad_row=0) -> dict:
    """A PointCloud2 laid out as declared: x, y, z of type ``code`` then an intensity float, each
    point padded by ``pad_point`` bytes and each row by ``pad_row``."""
    grid = pts if pts.ndim == 3 else pts[None]
    h, w = grid.shape[:2]
    size = np.dtype(code).itemsize
    order = ">" if big else "<"
    step = 3 * size + 4 + pad_point
    dt = np.dtype({"names": ["x", "y", "z", "intensity"], "formats": [order + code] * 3 + [order + "f4"],
                   "offsets": [0, size, 2 * size, 3 * size], "itemsize": step})
    rec = np.zeros((h, w), dtype=dt)
    for i, k in enumerate("xyz"):
        rec[k] = grid[..., i]
    rec["intensity"] = 7.0
    rows = rec.view(np.uint8).reshape(h, w * step)
    data = np.concatenate([rows, np.full((h, pad_row), 0xAB, np.uint8)], axis=1).tobytes()
    fields = [{"name": n, "offset": o, "datatype": CODES[code] if n != "intensity" else 7, "count": 1}
              for n, o in zip(["x", "y", "z", "intensity"], [0, size, 2 * size, 3 * size])]
    return {"header": header(ns, "sensor"), "height": h, "width": w, "fields": fields, "is_bigendian": big,
            "point_step": step, "row_step": w * step + pad_row, "data": data, "is_dense": False}


def _decoded(d):
    """The message dict as rosbags' message object, for decoding without a bag."""
    from tests.io._ros_writers import _build, _store

    return _build(_store(2), "sensor_msgs/msg/PointCloud2", d, 2)


@pytest.mark.parametrize("code,big,pad_row", [("f4", False, 0), ("f8", True, 3), ("i2", False, 2), ("u1", True, 0)])
def test_point_cloud_layouts(code, big, pad_row):
    from contacthmm.io.ros_clouds import cloud_points

    pts = membrane(3)
    if code[0] in "iu":
        pts = np.nan_to_num(np.round(pts * 1000)).clip(0, 120)  # integer coordinates (mm)
    got = cloud_points(_decoded(cloud_msg(pts, 0, code=code, big=big, pad_row=pad_row)), "t")
    expect = pts.astype(code).astype(np.float64) if code != "f8" else pts
    np.testing.assert_array_equal(got, expect)
    flat = cloud_points(_decoded(cloud_msg(pts.reshape(-1, 3), 0, code=code, big=big)), "t")
    assert flat.shape == (H * W, 3)
    np.testing.assert_array_equal(flat, expect.reshape(-1, 3))
    broken = cloud_msg(pts, 0, code=code)
    broken["data"] = broken["data"][:-5]
    with pytest.raises(DataError, match=r"declares 6 x 8 points .* but holds"):
        cloud_points(_decoded(broken), "t")
    no_z = cloud_msg(pts, 0, code=code)
    no_z["fields"] = [f for f in no_z["fields"] if f["name"] != "z"]
    with pytest.raises(DataError, match=r"has no field 'z'"):
        cloud_points(_decoded(no_z), "t")


ANGLE = 0.3  # the sensor is turned 0.3 rad about x in the world


def sensor_recording(frames=12, pad_row=0):
    """Clouds at 10 Hz from 0.1 s; /tf world -> sensor at 20 Hz moving along y; /cmd (Float64) at
    25 Hz, cmd = 2 t; /mode (Int32) once at 0."""
    q = (np.sin(ANGLE / 2), 0.0, 0.0, np.cos(ANGLE / 2))
    clouds = [((100 + 100 * k) * MS, cloud_msg(membrane(k), (100 + 100 * k) * MS, pad_row=pad_row))
              for k in range(frames)]
    tf = [(t * MS, {"transforms": [transform("world", "sensor", t * MS, (0.1, t / 1e3, 0.0), q)]})
          for t in range(0, 100 * frames + 151, 50)]
    return {
        "/tactile/points": ("sensor_msgs/msg/PointCloud2", clouds),
        "/tf": ("tf2_msgs/msg/TFMessage", tf),
        "/cmd": ("std_msgs/msg/Float64", [(t * MS, {"data": 2 * t / 1e3}) for t in range(0, 100 * frames + 151, 40)]),
        "/mode": ("std_msgs/msg/Int32", [(0, {"data": 3})]),
    }


def as_sent(k: int) -> np.ndarray:
    """Reading k as the float32 cloud carries it."""
    return membrane(k).astype(np.float32).astype(np.float64)


def expected_pose(t_s: float) -> np.ndarray:
    c, s = np.cos(ANGLE), np.sin(ANGLE)
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]
    T[:3, 3] = (0.1, t_s, 0.0)
    return T


@pytest.mark.parametrize("kind", ["mcap-file", "sqlite3", "ros1"])
def test_bag_features_equal_extract_features(tmp_path, kind):
    from contacthmm.lfd.bag_recordings import featurize_bags

    rec = sensor_recording(pad_row=2 if kind == "ros1" else 0)
    if kind == "mcap-file":
        bag = write_mcap(tmp_path / "press.mcap", rec)
    elif kind == "ros1":
        bag = write_ros1(tmp_path / "press.bag", rec)
    else:
        bag = write_ros2(tmp_path / "press", rec)
    lines = []
    demos = featurize_bags(bag, "/tactile/points", reference_frames=2, pose=("world", "sensor"),
                           outputs={"vy": "/cmd.data", "mode": "/mode.data"}, spec=("c", "lambda", "e1"),
                           log=lines.append)
    d = demos[0]
    assert demos.ids == ["press"] and len(d) == 12 and d.output_names == ("vy", "mode")
    ref = (as_sent(0) + as_sent(1)) / 2  # the NaN pixels are the same in both
    for k in range(12):
        f = extract_features(as_sent(k), ref, camera_pose=expected_pose(0.1 + 0.1 * k))
        np.testing.assert_allclose(d.inputs[k], f.vector(("c", "lambda", "e1")), rtol=0, atol=1e-14)
        assert d.meta["in_contact"][k] == str(int(f.in_contact))
    assert d.meta["in_contact"].tolist()[:3] == ["0", "0", "1"]
    np.testing.assert_allclose(d.outputs[:, 0], 2 * (0.1 + 0.1 * np.arange(12)), atol=1e-12)  # interpolated
    np.testing.assert_array_equal(d.outputs[:, 1], 3.0)  # an Int32 published once is held on
    assert lines == ["times: receive times for /cmd, /mode, /tactile/points, /tf",
                     "press: 12 clouds on /tactile/points, 12 kept"]


def test_reference_file_camera_frame_and_the_command_line(tmp_path, capsys):
    from contacthmm.cli.main import main
    from contacthmm.data.demo_format import read_demos
    from contacthmm.lfd.bag_recordings import featurize_bags

    bag = write_mcap(tmp_path / "a.mcap", sensor_recording())
    ref = membrane(0)
    np.save(tmp_path / "ref.npy", ref)
    cam = featurize_bags(bag, "/tactile/points", reference=tmp_path / "ref.npy", time="header")
    for k in (0, 5, 11):
        f = extract_features(as_sent(k), ref)
        np.testing.assert_array_equal(cam[0].inputs[k], f.vector(("c", "lambda", "e1")))
    out = tmp_path / "demos.csv"
    assert main(["lfd", "featurize", str(bag), "--cloud", "/tactile/points", "--reference", str(tmp_path / "ref.npy"),
                 "--pose", "world:sensor", "--output", "vy=/cmd.data", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "a: 12 clouds on /tactile/points, 12 kept" in printed
    demos = read_demos(out)
    assert demos.output_names == ("vy",) and len(demos[0]) == 12
    f = extract_features(as_sent(7), ref, camera_pose=expected_pose(0.8))
    np.testing.assert_allclose(demos[0].inputs[7], f.vector(("c", "lambda", "e1")), atol=1e-12)
    assert main(["lfd", "featurize", str(bag), "--cloud", "/tactile/points", "--out", str(tmp_path / "x.csv")]) == 2
    assert "give the undeformed reference" in capsys.readouterr().err
    (tmp_path / "recordings").mkdir()
    assert main(["lfd", "featurize", str(tmp_path / "recordings"), "--pose", "world:sensor",
                 "--out", str(tmp_path / "y.csv")]) == 2
    assert "--pose: only for ROS bags, which need --cloud TOPIC" in capsys.readouterr().err
    assert main(["lfd", "featurize", str(bag), "--cloud", "/tactile/points", "--reference-frames", "1",
                 "--output", "vy", "--out", str(tmp_path / "z.csv")]) == 2
    assert "--output vy: give NAME=FIELD" in capsys.readouterr().err
    assert not (tmp_path / "z.csv").exists() and not (tmp_path / "x.csv").exists()


def test_bag_recording_errors(tmp_path):
    from contacthmm.lfd.bag_recordings import featurize_bags

    rec = sensor_recording(frames=4)
    bag = write_ros2(tmp_path / "b", rec)
    with pytest.raises(DataError, match=r"topic /cmd has the type std_msgs/msg/Float64, not sensor_msgs/PointCloud2"):
        featurize_bags(bag, "/cmd", reference_frames=1)
    with pytest.raises(DataError, match=r"fewer than the 9 asked for the reference"):
        featurize_bags(bag, "/tactile/points", reference_frames=9)
    with pytest.raises(DataError, match=r"frame 'hand' is not in /tf"):
        featurize_bags(bag, "/tactile/points", reference_frames=1, pose=("world", "hand"))
    with pytest.raises(DataError, match=r"the clouds have \(6, 8\) points but the reference has \(5, 3\)"):
        featurize_bags(bag, "/tactile/points", reference=np.zeros((5, 3, 3)))
    growing = {"/tactile/points": ("sensor_msgs/msg/PointCloud2", [
        (k * 100 * MS, cloud_msg(membrane(k).reshape(-1, 3)[: 40 + k], k * 100 * MS)) for k in range(3)])}
    g = write_ros2(tmp_path / "g", growing)
    with pytest.raises(DataError, match=r"cloud 1 has \(41,\) points but the first had \(40,\).*keep its size"):
        featurize_bags(g, "/tactile/points", reference_frames=1)
