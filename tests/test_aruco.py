"""The overhead ArUco tracker against frames rendered from a known camera: a pinhole camera 0.85 m above the
table, tilted 8°, sees printed markers (white paper around each) lying on the table and on the objects.
Each marker image is warped onto the pixels its corners project to, so the poses it should give are known."""
import json

import cv2
import numpy as np
import pytest

from bitouch_mjx.deploy import aruco, camera
from fake_capture import Capture

SIZE = (1280, 720)
K = np.array([[900.0, 0, 640], [0, 900.0, 360], [0, 0, 1]])
TABLE = {10: (-0.25, -0.15, 0.0), 11: (0.25, -0.15, 0.0), 12: (0.25, 0.15, 90.0), 13: (-0.25, 0.15, 0.0)}


def camera_pose(tilt_deg=8.0, position=(0.02, -0.05, 0.85)) -> np.ndarray:
    """task ← camera: looking down (camera x along task x, y along task −y), tilted about task x."""
    t = np.eye(4)
    down = np.diag([1.0, -1.0, -1.0])
    a = np.deg2rad(tilt_deg)
    tilt = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    t[:3, :3], t[:3, 3] = tilt @ down, position
    return t


def marker_pose(x, y, z, yaw_deg) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = aruco._rot_z(np.deg2rad(yaw_deg)), (x, y, z)
    return t


def config(**kw) -> aruco.TrackerConfig:
    base = dict(camera_matrix=K.tolist(), dist_coeffs=[0.0] * 5, table_markers=TABLE, table_marker_size_m=0.04,
                objects=(aruco.ObjectMarker(0, 0.03, offset_m=(0.0, 0.0, -0.025), yaw_offset_deg=90.0),),
                frame_size=SIZE, calibration_frames=2)
    return aruco.TrackerConfig(**{**base, **kw})


def render(markers, task_from_camera=None, supersample=4) -> np.ndarray:
    """A gray table seen by the camera, with each (id, size_m, task ← marker) printed on white paper.
    Drawn at 4× and shrunk by area, as a lens and sensor average, so that edges are not aliased."""
    task_from_camera = camera_pose() if task_from_camera is None else task_from_camera
    camera_from_task = np.linalg.inv(task_from_camera)
    rvec, tvec = cv2.Rodrigues(camera_from_task[:3, :3])[0], camera_from_task[:3, 3]
    n = supersample
    k = K * [[n], [n], [1]]
    k[:2, 2] += (n - 1) / 2  # pixel centres: u = (u_n + 0.5) / n − 0.5
    big = (SIZE[0] * n, SIZE[1] * n)
    frame = np.full(big[::-1], 110.0)
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    px = 240
    source = np.array([[-0.5, -0.5], [px - 0.5, -0.5], [px - 0.5, px - 0.5], [-0.5, px - 0.5]], np.float32)
    for marker_id, size, pose in markers:
        def project(square):
            points = (pose @ np.c_[square, np.ones(4)].T).T[:, :3]
            return cv2.projectPoints(points, rvec, tvec, k, None)[0].reshape(4, 2)

        paper = project(aruco._square(size * 1.6))
        cv2.fillConvexPoly(frame, np.round(paper * 16).astype(np.int32), 255.0, cv2.LINE_AA, shift=4)
        image = cv2.aruco.generateImageMarker(dictionary, marker_id, px, borderBits=1)
        corners = project(aruco._square(size))
        x0, y0 = np.maximum(np.floor(corners.min(0)).astype(int) - 2, 0)  # warp only the marker's box
        x1, y1 = np.minimum(np.ceil(corners.max(0)).astype(int) + 3, big)
        h = cv2.getPerspectiveTransform(source, (corners - [x0, y0]).astype(np.float32))
        box = (x1 - x0, y1 - y0)
        warped = cv2.warpPerspective(image, h, box, flags=cv2.INTER_LINEAR, borderValue=255)
        mask = cv2.warpPerspective(np.full_like(image, 255), h, box, flags=cv2.INTER_LINEAR) / 255.0
        frame[y0:y1, x0:x1] = frame[y0:y1, x0:x1] * (1 - mask) + warped * mask
    return np.round(cv2.resize(frame, SIZE, interpolation=cv2.INTER_AREA)).astype(np.uint8)


def table_scene():
    return [(i, 0.04, marker_pose(x, y, 0.0, yaw)) for i, (x, y, yaw) in TABLE.items()]


def test_the_camera_is_located_from_the_table_markers():
    frame = render(table_scene())
    seen = aruco.Detector("DICT_4X4_50")(frame)
    assert sorted(seen) == sorted(TABLE)
    task_from_camera, rms = aruco.locate_camera([seen], config())
    assert rms < 0.3
    true = camera_pose()
    np.testing.assert_allclose(task_from_camera[:3, 3], true[:3, 3], atol=2e-3)  # metres
    angle = np.rad2deg(np.arccos(np.clip((np.trace(task_from_camera[:3, :3].T @ true[:3, :3]) - 1) / 2, -1, 1)))
    assert angle < 0.2


def test_an_objects_pose_comes_from_its_marker_through_its_offset():
    # The marker lies on the object's top face 50 mm up, turned 30°: the object's centre is 25 mm below it,
    # and its yaw 90° more (the marker's x axis along the object's y, e.g. bi_reorient's long axis).
    scene = table_scene() + [(0, 0.03, marker_pose(0.06, -0.03, 0.05, 30.0))]
    tracker = aruco.ObjectTracker(Capture([render(scene)]), config())
    pose = tracker()
    assert pose.shape == (1, 4)
    np.testing.assert_allclose(pose[0, :2], [0.06, -0.03], atol=1.5e-3)
    # A small marker's depth is its weak axis: its corners sit ~0.2 px inside the printed square, so a 32 px
    # marker reads ~6 mm far (below). Heights relative to the start are better (next test).
    assert abs(pose[0, 2] - 0.025) < 10e-3
    assert abs(np.rad2deg(pose[0, 3]) - 120.0) < 1.0


def test_two_objects_in_the_envs_order_and_yaw_wrapped():
    markers = (aruco.ObjectMarker(4, 0.03, (0, 0, -0.025)), aruco.ObjectMarker(2, 0.03, (0, 0, -0.025)))
    scene = table_scene() + [(2, 0.03, marker_pose(-0.08, 0.02, 0.05, 0.0)),
                             (4, 0.03, marker_pose(0.09, 0.01, 0.05, 200.0))]
    tracker = aruco.ObjectTracker(Capture([render(scene)]), config(objects=markers))
    pose = tracker()
    np.testing.assert_allclose(pose[:, :2], [[0.09, 0.01], [-0.08, 0.02]], atol=1.5e-3)
    np.testing.assert_allclose(np.rad2deg(pose[:, 3]), [-160.0, 0.0], atol=1.0)
    np.testing.assert_allclose(pose[:, 2], 0.025, atol=10e-3)
    # the paper's gathering success: the two markers' centres within 7 cm
    assert np.linalg.norm(pose[0, :2] - pose[1, :2]) == pytest.approx(0.1703, abs=2e-3)


def test_a_lifted_object_reads_its_rise_to_4_mm():
    # bi_lift's goals are 18 mm apart with a 9 mm tolerance, from the start height the tracker itself reads
    markers = (aruco.ObjectMarker(0, 0.03, (0.0, 0.0, -0.04)),)
    heights = []
    for z in (0.08, 0.17):
        tracker = aruco.ObjectTracker(Capture([render(table_scene() + [(0, 0.03, marker_pose(0.01, 0.0, z, 90.0))])]),
                                      config(objects=markers))
        heights.append(tracker()[0, 2])
    assert heights[1] - heights[0] == pytest.approx(0.09, abs=4e-3)


def test_a_hidden_marker_keeps_its_last_pose_then_stops_the_run():
    seen = render(table_scene() + [(0, 0.03, marker_pose(0.0, 0.0, 0.05, 0.0))])
    hidden = render(table_scene())
    frames = [seen, seen] + [seen] + [hidden] * 3  # two calibration frames, one seen, three hidden
    tracker = aruco.ObjectTracker(Capture(frames), config(max_missed=2))
    first = tracker()
    assert tracker.missed == [0]
    np.testing.assert_array_equal(tracker(), first)
    np.testing.assert_array_equal(tracker(), first)
    assert tracker.missed == [2]  # what the control loop logs (objects_missed)
    with pytest.raises(RuntimeError, match="not seen object marker 0 for 3 frame"):
        tracker()


def test_a_marker_never_seen_stops_before_the_run():
    with pytest.raises(RuntimeError, match=r"does not see object marker\(s\) \[0\]: place the objects"):
        aruco.ObjectTracker(Capture([render(table_scene())]), config())
    tracker = aruco.ObjectTracker(Capture([render(table_scene())]), config(), require_objects=False)
    with pytest.raises(RuntimeError, match="marker 0 for 1 frame.*nor ever"):
        tracker()


def test_a_marker_seen_twice_is_not_trusted():
    one = render(table_scene() + [(0, 0.03, marker_pose(0.0, 0.0, 0.05, 0.0))])
    two = render(table_scene() + [(0, 0.03, marker_pose(0.0, 0.0, 0.05, 0.0)),
                                  (0, 0.03, marker_pose(0.1, 0.05, 0.05, 0.0))])
    with pytest.raises(RuntimeError, match=r"\[0\] \(\[0\] seen twice\)"):
        aruco.ObjectTracker(Capture([two]), config())
    tracker = aruco.ObjectTracker(Capture([one, one, one, two]), config(max_missed=0))
    tracker()
    with pytest.raises(RuntimeError, match=r"marker 0 \(seen twice\) for 1 frame"):
        tracker()
    doubled = table_scene() + [(10, 0.04, marker_pose(0.0, 0.1, 0.0, 0.0))]
    with pytest.raises(RuntimeError, match=r"table marker\(s\) \[10\] seen twice"):
        aruco.ObjectTracker(Capture([render(doubled)]), config())


def test_a_known_marker_height_gives_the_pose_to_a_fraction_of_a_mm():
    # Where the marker stays on its plane (an object sliding on the table), its corners' rays meet that plane:
    # no depth to solve, so the height bias above does not move x and y, here at the view's edge.
    marker = aruco.ObjectMarker(0, 0.03, offset_m=(0.01, 0.0, -0.025), height_m=0.05)
    for x, y, yaw in ((0.18, 0.08, 30.0), (-0.2, -0.08, -100.0)):
        scene = table_scene() + [(0, 0.03, marker_pose(x, y, 0.05, yaw))]
        pose = aruco.ObjectTracker(Capture([render(scene)]), config(objects=(marker,)))()[0]
        a = np.deg2rad(yaw)
        expected = [x + 0.01 * np.cos(a), y + 0.01 * np.sin(a), 0.025]  # the offset turns with the marker
        np.testing.assert_allclose(pose[:3], expected, atol=5e-4)
        assert abs(np.rad2deg(pose[3]) - yaw) < 0.6


def test_the_upright_pose_is_kept_where_a_small_marker_has_two():
    # Corners projected exactly, plus 0.1 px of noise: about 1 in 12 of such solves prefers a pose tilted
    # 10–50°, whose yaw is degrees off; bi_reorient's subgoal tolerance is 2.3°.
    rng = np.random.default_rng(0)
    cfg, cam = config(), camera_pose()
    camera_from_task = np.linalg.inv(cam)
    rvec, tvec = cv2.Rodrigues(camera_from_task[:3, :3])[0], camera_from_task[:3, 3]
    marker = aruco.ObjectMarker(0, 0.03)
    errors = []
    for _ in range(100):
        x, y, yaw = rng.uniform(-0.2, 0.2), rng.uniform(-0.12, 0.12), rng.uniform(-180, 180)
        pose = marker_pose(x, y, 0.05, yaw)
        points = (pose @ np.c_[aruco._square(0.03), np.ones(4)].T).T[:, :3]
        pixels = cv2.projectPoints(points, rvec, tvec, K, None)[0].reshape(4, 2) + rng.normal(0, 0.1, (4, 2))
        got = aruco.object_pose(pixels, marker, cam, cfg)
        errors.append(abs((np.rad2deg(got[3]) - yaw + 180) % 360 - 180))
    assert max(errors) < 1.5, max(errors)


def test_calibration_needs_every_table_marker_and_a_consistent_fit():
    hidden = [(i, s, p) for i, s, p in table_scene() if i != 12]
    with pytest.raises(RuntimeError, match=r"does not see table marker\(s\) \[12\]"):
        aruco.ObjectTracker(Capture([render(hidden)]), config())
    moved = {**TABLE, 11: (0.30, -0.15, 0.0)}  # a marker 50 mm from where the config says
    with pytest.raises(RuntimeError, match="px RMS"):
        aruco.ObjectTracker(Capture([render(table_scene())]), config(table_markers=moved))


def test_open_checks_the_frame_size_and_releases_the_camera(monkeypatch):
    made = []

    def capture(source):
        made.append(Capture([np.zeros((480, 640), np.uint8)]))
        return made[-1]

    monkeypatch.setattr(camera.cv2, "VideoCapture", capture)
    with pytest.raises(RuntimeError, match="640×480 frames, not 1280×720"):
        aruco.ObjectTracker.open(config())
    assert made[0].released


@pytest.mark.parametrize("change, message", [
    (dict(camera_matrix=[[900, 0, 640], [0, 900, 360]]), "camera_matrix must be"),
    (dict(dist_coeffs=[0.1, 0.2, 0.3]), "dist_coeffs"),
    (dict(dictionary="DICT_9X9_50"), "unknown ArUco dictionary"),
    (dict(camera_matrix=[[900, 0, 640], [0, 900, 360], [0, 0, 0]]), "camera_matrix must be"),
    (dict(table_markers={10: TABLE[10], 11: TABLE[11]}), "at least 3 table markers"),
    (dict(table_markers={**TABLE, 0: (0.1, 0.2, 0.0)}), "distinct"),
    (dict(table_markers={**TABLE, 5: (0.1, 0.2)}), "table marker 5 must be"),
    (dict(frame_size=[1280]), "frame_size must be"),
    (dict(calibration_frames=2.5), "calibration_frames must be a whole number"),
    (dict(camera=[0]), "camera must be"),
    (dict(table_marker_size_m=0.0), "table_marker_size_m must be a positive"),
    (dict(objects=()), "each object's marker"),
])
def test_bad_configs_are_refused_in_one_line(change, message):
    with pytest.raises(ValueError, match=message):
        config(**change)


def test_a_config_file_round_trips_and_a_bad_one_is_one_line(tmp_path):
    path = tmp_path / "tracker.json"
    path.write_text(json.dumps(dict(
        camera=2, camera_matrix=K.tolist(), dist_coeffs=[0.0] * 5, frame_size=list(SIZE),
        table_markers={str(k): list(v) for k, v in TABLE.items()}, table_marker_size_m=0.04,
        objects=[dict(id=0, size_m=0.03, offset_m=[0, 0, -0.025], yaw_offset_deg=90)])))
    loaded = aruco.TrackerConfig.load(path)
    assert loaded.camera == 2 and loaded.table_markers[12] == (0.25, 0.15, 90.0) and loaded.frame_size == SIZE
    assert config(camera="2").camera == 2 and config(camera="/dev/video2").camera == "/dev/video2"
    assert loaded.objects[0].offset_m == (0, 0, -0.025) and loaded.objects[0].yaw_offset_deg == 90
    path.write_text('{"camera": 0}')
    with pytest.raises(ValueError, match="cannot read the tracker config .*KeyError"):
        aruco.TrackerConfig.load(path)


def write_config(tmp_path, **change) -> "Path":
    path = tmp_path / "tracker.json"
    raw = dict(camera="overhead", camera_matrix=K.tolist(), dist_coeffs=[0.0] * 5, frame_size=list(SIZE),
               table_markers={str(k): list(v) for k, v in TABLE.items()}, table_marker_size_m=0.04,
               calibration_frames=1, objects=[dict(id=0, size_m=0.03, offset_m=[0, 0, -0.025])])
    path.write_text(json.dumps({**raw, **change}))
    return path


def test_the_printed_markers_are_detected_as_their_ids(tmp_path, capsys):
    from bitouch_mjx import track_objects

    assert track_objects.main(["--tracker", str(write_config(tmp_path)), "--print-markers", str(tmp_path / "m")]) == 0
    files = sorted((tmp_path / "m").iterdir())
    assert [f.name for f in files] == ["marker0_30mm.png", "marker10_40mm.png", "marker11_40mm.png",
                                       "marker12_40mm.png", "marker13_40mm.png"]
    detect = aruco.Detector("DICT_4X4_50")
    for f in files:
        image = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        corners = detect(image)
        assert list(corners) == [int(f.name[6:].split("_")[0])]
        side = np.linalg.norm(corners[list(corners)[0]][1] - corners[list(corners)[0]][0])
        assert side == pytest.approx(track_objects.MARKER_PX, abs=2)  # the black square fills its 600 px


def test_watching_prints_the_camera_and_each_frames_poses(tmp_path, monkeypatch, capsys):
    from bitouch_mjx import track_objects

    shown = render(table_scene() + [(0, 0.03, marker_pose(0.05, 0.04, 0.05, 20.0))])
    frames = [shown, shown, render(table_scene())]
    monkeypatch.setattr(camera.cv2, "VideoCapture", lambda source: Capture(frames))
    assert track_objects.main(["--tracker", str(write_config(tmp_path)), "--frames", "2"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("camera located from 4 table marker(s):") and "px RMS" in out[0]
    x, y, z = (float(v) for v in out[0].split("at (")[1].split(")")[0].split(", "))
    assert np.allclose([x, y, z], 1e3 * camera_pose()[:3, 3], atol=3)
    assert out[1].startswith("frame 0: object 0 (50.") and "(unseen" not in out[1]
    assert "(unseen for 1, last pose held)" in out[2]


@pytest.mark.parametrize("argv, change, message", [
    (["--frames", "0"], {}, "argument --frames: must be positive, got 0"),
    (["--fraems", "3"], {}, "unrecognized arguments"),
    ([], dict(camera_matrix=[[900, 0, 640]]), "camera_matrix must be"),
    ([], dict(table_markers={**{str(k): v for k, v in TABLE.items()}, "14": [0.1, 0.1, 0.0]}),
     r"does not see table marker(s) [14]"),
])
def test_track_objects_rejects_bad_input_in_one_line(argv, change, message, tmp_path, monkeypatch, capsys):
    from bitouch_mjx import track_objects

    monkeypatch.setattr(camera.cv2, "VideoCapture", lambda source: Capture([render(table_scene())]))
    try:
        code = track_objects.main(["--tracker", str(write_config(tmp_path, **change)), *argv])
    except SystemExit as e:  # argparse's own errors
        code = e.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
