"""Camera files (KITTI, ROS camera_info, OpenCV FileStorage, plain numbers) and lens undistortion."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sneroadseg.calib import Calibration
from sneroadseg.camera import Camera, read_camera, write_opencv_yaml, write_ros_yaml
from sneroadseg.io import png_size

K640 = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# --------------------------------------------------------------------------- the KITTI frames in other formats


def test_kitti_calib_as_ros_and_opencv_gives_the_same_calibration(kitti_root: Path, tmp_path: Path):
    calibs = sorted((kitti_root / "training" / "calib").glob("*.txt"))
    assert len(calibs) >= 100
    for calib_file in calibs:
        kitti = Calibration.from_file(calib_file)
        size = tuple(reversed(png_size(kitti_root / "training" / "image_2" / f"{calib_file.stem}.png")))
        ros, ocv, xml = (tmp_path / f"{calib_file.stem}{s}" for s in (".yaml", "_cv.yaml", ".xml"))
        write_ros_yaml(ros, kitti.K, size, P=kitti.P2)
        write_opencv_yaml(ocv, kitti.K, size)
        write_opencv_yaml(xml, kitti.K, size)
        from_kitti = read_camera(calib_file)
        assert from_kitti.calibration.P2.tobytes() == kitti.P2.tobytes()
        assert from_kitti.calibration.Tr_cam_to_road.tobytes() == kitti.Tr_cam_to_road.tobytes()
        cam_ros = read_camera(ros)
        assert cam_ros.calibration.P2.tobytes() == kitti.P2.tobytes(), calib_file.name   # bit for bit
        assert cam_ros.size == size
        for cam in (from_kitti, cam_ros, read_camera(ocv), read_camera(xml)):
            assert cam.intrinsics == kitti.intrinsics, (calib_file.name, cam.source)
            assert cam.K.tobytes() == kitti.K.tobytes()
            und = cam.undistorter(size)
            assert und.is_identity
            rgb = np.zeros((size[1], size[0], 3), np.uint8)
            assert und.rgb(rgb) is rgb   # no resampling at all without distortion


# --------------------------------------------------------------------------- the formats


def test_ros_message_layouts(tmp_path: Path):
    ros1 = _write(tmp_path, "ros1.yaml", """header:
  seq: 12
  stamp:
    secs: 0
    nsecs: 0
  frame_id: "camera"   # a comment
height: 480
width: 640
distortion_model: "plumb_bob"
D: [-0.1, 0.01, 0.0, 0.0, 0.0]
K: [500.0, 0.0, 319.5, 0.0, 500.0, 239.5,
    0.0, 0.0, 1.0]
R: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
P: [500.0, 0.0, 319.5, 0.0, 0.0, 500.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]
binning_x: 0
roi: {x_offset: 0, y_offset: 0, height: 0, width: 0, do_rectify: False}
---
""")
    ros2 = _write(tmp_path, "ros2.yaml", """height: 480
width: 640
distortion_model: plumb_bob
d:
- -0.1
- 0.01
- 0.0
- 0.0
- 0.0
k:
- 500.0
- 0.0
- 319.5
- 0.0
- 500.0
- 239.5
- 0.0
- 0.0
- 1.0
""")
    for p in (ros1, ros2):
        cam = read_camera(p)
        assert cam.size == (640, 480)
        assert cam.intrinsics == (500.0, 500.0, 319.5, 239.5)
        assert cam.distortion.tolist() == [-0.1, 0.01, 0.0, 0.0, 0.0]
        assert not cam.is_pinhole


def test_plain_text_camera(tmp_path: Path):
    cam = read_camera(_write(tmp_path, "c.txt", "# fx fy cx cy\n721.5 721.5 609.5 172.8\n"))
    assert cam.intrinsics == (721.5, 721.5, 609.5, 172.8) and cam.is_pinhole and cam.size is None
    cam = read_camera(_write(tmp_path, "d.txt", "700 710 600 180 -0.1 0.02 0.001 0.002 0.003"))
    assert cam.distortion.tolist() == [-0.1, 0.02, 0.001, 0.002, 0.003]
    assert cam.calibration.P2.tolist() == [[700, 0, 600, 0], [0, 710, 180, 0], [0, 0, 1, 0]]


ROS_OK = """image_width: 640
image_height: 480
camera_matrix: {rows: 3, cols: 3, data: [500, 0, 319.5, 0, 500, 239.5, 0, 0, 1]}
distortion_model: plumb_bob
distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}
"""


@pytest.mark.parametrize("text, message", [
    ("image_width: 640\nimage_height: 480\ndistortion_model: plumb_bob\n", "missing camera_matrix"),
    (ROS_OK.replace("[500, 0, 319.5", "[0, 0, 319.5"), "focal lengths fx=0"),
    (ROS_OK.replace("[500, 0, 319.5", "[-500, 0, 319.5"), "focal lengths fx=-500"),
    (ROS_OK.replace("data: [0, 0, 0, 0, 0]", "data: [0, 0, 0]").replace("cols: 5", "cols: 3"),
     "distortion_coefficients has 3 coefficients"),
    (ROS_OK.replace("cols: 5", "cols: 4"), "says 1 x 4 but holds 5 values"),
    (ROS_OK.replace("plumb_bob", "equidistant"), "distortion_model 'equidistant' is not supported"),
    (ROS_OK.replace("image_height: 480\n", ""), "has image_width but not image_height"),
    (ROS_OK.replace("image_width: 640", "image_width: -640"), "both must be positive"),
    (ROS_OK.replace("data: [0, 0, 0, 0, 0]", "data: [-0.9, 0, 0, 0, 0]"), "distortion folds the image"),
    (ROS_OK.replace("319.5, 0, 500", "319.5, 0, abc"), "camera_matrix must hold numbers"),
    ("1 2 3\n", "(4 to 9 numbers), got 3"),
    ("<opencv_storage><camera_matrix>", "not a readable OpenCV FileStorage file"),
    ("P2: 1 2 3\n", "P2 needs 12 values, got 3"),
])
def test_bad_camera_files_name_the_file_and_field(tmp_path: Path, text: str, message: str):
    p = _write(tmp_path, "bad.yaml" if not text.startswith("<") else "bad.xml", text)
    with pytest.raises(ValueError, match="bad") as info:
        read_camera(p)
    assert str(p) in str(info.value)
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_missing_file(tmp_path: Path):
    with pytest.raises(FileNotFoundError, match="no such camera file"):
        read_camera(tmp_path / "none.yaml")


def test_opencv_file_without_intrinsics(tmp_path: Path):
    p = tmp_path / "empty.yaml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.release()
    with pytest.raises(ValueError, match=r"empty\.yaml: missing camera_matrix"):
        read_camera(p)


# --------------------------------------------------------------------------- image size


def test_resized_images_scale_the_intrinsics(tmp_path: Path):
    p = tmp_path / "cam.yaml"
    write_ros_yaml(p, K640, (640, 480))
    cam = read_camera(p)
    half = cam.for_size((320, 240))
    # A point's pixel centre scales with the image: u' = s (u + 0.5) - 0.5.
    x = np.array([0.3, -0.2, 4.0])
    u, v, w = cam.calibration.P2 @ np.append(x, 1.0)
    u2, v2, w2 = half.calibration.P2 @ np.append(x, 1.0)
    assert np.allclose([u2 / w2, v2 / w2], [0.5 * (u / w + 0.5) - 0.5, 0.5 * (v / w + 0.5) - 0.5])
    assert cam.for_size((640, 480)) is cam
    assert cam.for_size((321, 240)).size == (321, 240)   # within a pixel of the aspect ratio
    with pytest.raises(ValueError, match=r"cam\.yaml: the image is 640 x 360 but the camera file is for 640 x 480"):
        cam.undistorter((640, 360))


def test_undistorter_checks_shapes(tmp_path: Path):
    cam = read_camera(_write(tmp_path, "c.txt", "500 500 319.5 239.5 -0.05"))
    und = cam.undistorter((640, 480))
    with pytest.raises(ValueError, match="depth must be 480 x 640"):
        und.depth(np.zeros((240, 320), np.float32))
    with pytest.raises(ValueError, match="image must be 480 x 640"):
        und.rgb(np.zeros((480, 640, 2), np.uint8))
    assert cam.undistorter((640, 480)) is und   # maps made once per size


def test_folding_distortion_is_refused(tmp_path: Path):
    cam = read_camera(_write(tmp_path, "fold.txt", "721.5 721.5 609.5 172.8 -0.5"))   # no size in the file
    with pytest.raises(ValueError, match=r"fold\.txt: the distortion folds the image"):
        cam.undistorter((1242, 375))
    assert read_camera(_write(tmp_path, "mild.txt", "721.5 721.5 609.5 172.8 -0.1")).undistorter((1242, 375))
    tangential = read_camera(_write(tmp_path, "tang.txt", "721.5 721.5 609.5 172.8 0 0 1.5 0"))
    with pytest.raises(ValueError, match=r"tang\.txt: the distortion folds the image: the undistortion map"):
        tangential.undistorter((1242, 375))


# --------------------------------------------------------------------------- undistortion


def _undistort_points(px: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Normalised undistorted coordinates of distorted pixels (fixed point, to 1e-12)."""
    k1, k2, p1, p2, k3 = dist
    xd, yd = (px[:, 0] - K[0, 2]) / K[0, 0], (px[:, 1] - K[1, 2]) / K[1, 1]
    x, y = xd.copy(), yd.copy()
    for _ in range(100):
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
        x = (xd - 2 * p1 * x * y - p2 * (r2 + 2 * x * x)) / radial
        y = (yd - p1 * (r2 + 2 * y * y) - 2 * p2 * x * y) / radial
    xy = np.stack([x, y], axis=1)
    back, _ = cv2.projectPoints(np.hstack([xy, np.ones((len(xy), 1))]), np.zeros(3), np.zeros(3), K, dist)
    assert np.abs(back[:, 0, :] - px).max() < 1e-6
    return xy


def test_undistortion_gives_the_pinhole_frames_normals():
    from sneroadseg.normals.choice import NormalChoice
    from sneroadseg.synth import SceneConfig, render, sample_scene

    w, h = 1242, 375
    scene = sample_scene(1, SceneConfig(size=(w, h)))
    pinhole = render(scene)
    K = pinhole.K
    dist = np.array([-0.08, 0.02, 0.001, -0.0005, 0.0])
    # The same scene through a distorted lens: one ray per distorted pixel, exact depth.
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    xy = _undistort_points(np.stack([u.ravel(), v.ravel()], axis=1), K, dist)
    hits = scene.cast(np.zeros(3), np.hstack([xy, np.ones((len(xy), 1))]))
    distorted = np.where(hits.hit, hits.point[:, 2], 0.0).astype(np.float32).reshape(h, w)
    assert np.abs(distorted - pinhole.depth)[pinhole.valid].max() > 0.1   # the lens moves the scene

    cam = Camera(Calibration(P2=np.hstack([K, np.zeros((3, 1))])), K, dist, size=(w, h))
    und = cam.undistorter((w, h))
    depth = und.depth(distorted)
    assert depth.dtype == np.float32 and depth.shape == (h, w)
    choice = NormalChoice()
    ref = choice.compute(pinhole.depth, K)
    got = choice.compute(depth, und.calibration.K)
    valid = (np.linalg.norm(ref, axis=2) > 0) & (np.linalg.norm(got, axis=2) > 0)
    assert valid.mean() > 0.8
    angle = np.degrees(np.arccos(np.clip((ref * got).sum(axis=2), -1.0, 1.0)))[valid]
    assert (angle < 0.5).mean() >= 0.95
    # No depth is invented: every undistorted depth lies between its source pixels' depths.
    assert depth[valid].min() >= distorted[distorted > 0].min() - 1e-4

    # RGB through the same maps: the distorted image undistorted is the pinhole image (bilinear blur aside).
    map_x, map_y = (a.reshape(h, w).astype(np.float32) for a in
                    (xy[:, 0] * K[0, 0] + K[0, 2], xy[:, 1] * K[1, 1] + K[1, 2]))
    distorted_rgb = cv2.remap(pinhole.rgb, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    back = und.rgb(distorted_rgb)
    inner = (slice(20, h - 20), slice(40, w - 40))
    assert np.abs(back[inner].astype(int) - pinhole.rgb[inner]).mean() < 6


def test_rectification_rotates_depth_into_the_rectified_frame(tmp_path: Path):
    a = np.radians(3.0)
    R = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
    p = tmp_path / "rect.yaml"
    write_ros_yaml(p, K640, (640, 480), R=R)
    cam = read_camera(p)
    und = cam.undistorter((640, 480))
    out = und.depth(np.full((480, 640), 5.0, np.float32))   # the plane z = 5 of the raw camera
    v, u = np.nonzero(out > 0)
    assert len(v) > 0.9 * out.size
    rays = np.linalg.inv(und.calibration.K) @ np.vstack([u, v, np.ones_like(u)])
    raw = R.T @ (rays * out[v, u])       # back into the raw camera's frame
    assert np.allclose(raw[2], 5.0, atol=1e-4)


# --------------------------------------------------------------------------- robustness

_PIECES = st.sampled_from(["camera_matrix:", " rows: 3", " cols: 3", " data: [1, 0, 2, 0, 1, 2, 0, 0, 1]",
                           "K: [", "]", "{", "}", "- 1", "  - 0.5", "D: []", "image_width: 64", "height: 0",
                           "%YAML:1.0", "---", "P2: 1 0 0 0 0 1 0 0 0 0 1 0", "# c", "'x'", "\t", ":", ",",
                           "1e400", "nan", "-", "distortion_model: plumb_bob", "<opencv_storage>"])


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(lines=st.lists(st.one_of(_PIECES, st.text(max_size=12)), max_size=12))
def test_any_text_is_a_camera_or_a_value_error(tmp_path_factory, lines):
    p = tmp_path_factory.mktemp("fuzz") / "cam.yaml"
    p.write_bytes("\n".join(lines).encode("utf-8", "replace"))
    try:
        cam = read_camera(p)
    except ValueError as exc:
        assert str(p) in str(exc) and "\n" not in str(exc)
    else:
        assert cam.intrinsics[0] > 0 and cam.intrinsics[1] > 0
