"""Object poses from ArUco markers seen by a fixed overhead camera, in the task frame.

The paper's robot measured its objects this way, for evaluation only (a marker on each reoriented object's
top centre; the two gathered objects' markers within 7 cm for a success). Here the measurement can also
advance the goals, as the simulator's truth does in training: `ControlLoop(objects=tracker)`, or
`run_robot --tracker tracker.json`. The policy itself still sees no image but the tactile ones.

    tracker = ObjectTracker.open(TrackerConfig.load("tracker.json"))   # finds the camera from the table markers
    poses = tracker()                   # (n_obj, 4): each object's centre x, y, z (m) and yaw (rad), task frame

The camera is located once, at open, from markers lying on the table at known task-frame poses (z = 0 is
the table top); each object's marker then gives the object's pose through its own offset, from where its
corners' rays meet its plane (a known height_m) or, for a lifted object, from its own PnP solve. Marker
frames are OpenCV's: the origin at the marker's centre, x to the right of the printed image, y to its top,
z out of its face, so a marker lying face up at yaw θ has its x axis at θ. OpenCV detects, refines, solves.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np

from bitouch_mjx.deploy import camera as camera_lib

MAX_CALIBRATION_RMS_PX = 2.0  # a worse fit means wrong intrinsics or table-marker poses, not noise
MIN_TABLE_MARKERS = 3


@dataclasses.dataclass(frozen=True)
class ObjectMarker:
    id: int
    size_m: float  # the black square's side
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the object's centre in the marker's frame
    yaw_offset_deg: float = 0.0  # the object's yaw minus the marker's
    # The marker's height above the table where it stays there (an object that slides, not one lifted): its
    # pose is then where its corners' rays meet that plane, ~10× more precise than its own PnP solve.
    height_m: float | None = None

    def __post_init__(self):
        offset = tuple(float(v) for v in self.offset_m)
        if len(offset) != 3 or not np.all(np.isfinite(offset)):
            raise ValueError(f"object marker {self.id}'s offset_m must be (x, y, z) in metres, got {list(offset)}")
        object.__setattr__(self, "offset_m", offset)
        if not isinstance(self.id, int) or self.id < 0:
            raise ValueError(f"a marker id must be a whole number ≥ 0, got {self.id!r}")
        if self.height_m is not None and not np.isfinite(self.height_m):
            raise ValueError(f"object marker {self.id}'s height_m must be a finite height in metres or null")


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    camera_matrix: tuple  # 3 × 3 intrinsics, from cv2.calibrateCamera at frame_size
    dist_coeffs: tuple
    table_markers: dict  # id → (x, y, yaw_deg) of a marker lying on the table, task frame (m)
    table_marker_size_m: float
    objects: tuple[ObjectMarker, ...]  # in the env's object order
    camera: int | str = 0  # OpenCV's index (a string of digits too) or a device path
    frame_size: tuple[int, int] = (1280, 720)  # width, height the intrinsics were calibrated at
    dictionary: str = "DICT_4X4_50"
    max_missed: int = 5  # control steps an object's marker may go unseen (its last pose held) before the run stops
    calibration_frames: int = 10

    def __post_init__(self):
        k = np.asarray(self.camera_matrix, float)
        if (k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0
                or not np.allclose(k[2], [0, 0, 1])):
            raise ValueError("camera_matrix must be a finite 3 × 3 matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with "
                             f"positive focal lengths, got {k.tolist()}")
        if isinstance(self.camera, str) and self.camera.isdigit():
            object.__setattr__(self, "camera", int(self.camera))
        if isinstance(self.camera, bool) or not isinstance(self.camera, (int, str)):
            raise ValueError(f"camera must be OpenCV's index or a device path, got {self.camera!r}")
        size = tuple(self.frame_size)
        if len(size) != 2 or not all(isinstance(v, int) and v > 0 for v in size):
            raise ValueError(f"frame_size must be [width, height] in pixels, got {list(size)}")
        object.__setattr__(self, "frame_size", size)
        for name in ("max_missed", "calibration_frames"):
            if not isinstance(getattr(self, name), int):
                raise ValueError(f"{name} must be a whole number, got {getattr(self, name)!r}")
        if np.asarray(self.dist_coeffs, float).size not in (0, 4, 5, 8, 12, 14):
            raise ValueError("dist_coeffs must have 0, 4, 5, 8, 12 or 14 values (OpenCV's models)")
        if not hasattr(cv2.aruco, self.dictionary) or not self.dictionary.startswith("DICT_"):
            raise ValueError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_4X4_50)")
        if len(self.table_markers) < MIN_TABLE_MARKERS:
            raise ValueError(f"give at least {MIN_TABLE_MARKERS} table markers, spread over the table: the camera is "
                             f"located from them (one alone puts objects mm off), got {len(self.table_markers)}")
        for i, pose in self.table_markers.items():
            if len(pose) != 3 or not np.all(np.isfinite(np.asarray(pose, float))):
                raise ValueError(f"table marker {i} must be (x, y, yaw_deg) on the table, got {list(pose)}")
        for name, value in (("table_marker_size_m", self.table_marker_size_m),
                            *((f"object marker {m.id}'s size_m", m.size_m) for m in self.objects)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive length in metres, got {value}")
        ids = [int(i) for i in self.table_markers] + [m.id for m in self.objects]
        if len(set(ids)) != len(ids):
            raise ValueError(f"marker ids must be distinct, got table {sorted(map(int, self.table_markers))} "
                             f"and objects {[m.id for m in self.objects]}")
        if not self.objects:
            raise ValueError("give each object's marker")
        if self.max_missed < 0 or self.calibration_frames < 1:
            raise ValueError("max_missed must be ≥ 0 and calibration_frames ≥ 1")

    @property
    def camera_name(self) -> str:
        return f"the overhead camera {self.camera!r}"

    @classmethod
    def load(cls, path: str | Path) -> "TrackerConfig":
        """From JSON with this class's fields (objects: a list of ObjectMarker's fields); ValueError in one line."""
        try:
            raw = json.loads(Path(path).read_text())
            objects = tuple(ObjectMarker(**m) for m in raw.pop("objects"))
            table = {int(k): tuple(float(x) for x in v) for k, v in raw.pop("table_markers").items()}
            return cls(objects=objects, table_markers=table, **raw)
        except (OSError, json.JSONDecodeError, KeyError, TypeError, AttributeError) as e:
            raise ValueError(f"cannot read the tracker config {path}: {type(e).__name__}: {e}") from None


def _square(size: float) -> np.ndarray:
    """A marker's corners in its own frame, in the order ArUco detects them (its image's top-left first)."""
    h = size / 2
    return np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], np.float64)


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def table_corners(config: TrackerConfig) -> dict[int, np.ndarray]:
    """Each table marker's four corners (4, 3) in the task frame."""
    return {int(i): np.array([x, y, 0.0]) + _square(config.table_marker_size_m) @ _rot_z(np.deg2rad(yaw)).T
            for i, (x, y, yaw) in config.table_markers.items()}


class Detector:
    def __init__(self, dictionary: str):
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX  # sub-pixel corners: ~0.1 px, not 0.5
        self._detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)),
                                                 params)
        self.duplicates: set[int] = set()

    def __call__(self, frame: np.ndarray) -> dict[int, np.ndarray]:
        """id → (4, 2) corner pixels of every marker seen once in the frame (BGR or gray); the ids seen more
        than once (which copy is the object?) are left out, and kept in `self.duplicates`."""
        gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
        corners, ids, _ = self._detector.detectMarkers(gray)
        ids = [] if ids is None else [int(i) for i in ids.ravel()]
        self.duplicates = {i for i in ids if ids.count(i) > 1}
        return {i: c.reshape(4, 2).astype(np.float64) for i, c in zip(ids, corners) if i not in self.duplicates}


def locate_camera(seen: list[dict[int, np.ndarray]], config: TrackerConfig) -> tuple[np.ndarray, float]:
    """The camera's pose from table markers seen in one or more frames: (4, 4) task ← camera transform and
    the fit's RMS reprojection error in pixels. Each corner is its median over the frames."""
    table = table_corners(config)
    missing = sorted(i for i in table if not any(i in s for s in seen))
    if missing:
        raise RuntimeError(f"the overhead camera does not see table marker(s) {missing}: it cannot be located")
    world = np.concatenate([table[i] for i in sorted(table)])
    pixels = np.concatenate([np.median([s[i] for s in seen if i in s], axis=0) for i in sorted(table)])
    k, dist = np.asarray(config.camera_matrix, float), np.asarray(config.dist_coeffs, float)
    ok, rvec, tvec = cv2.solvePnP(world, pixels, k, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise RuntimeError("cannot locate the overhead camera from the table markers")
    projected, _ = cv2.projectPoints(world, rvec, tvec, k, dist)
    rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - pixels) ** 2, -1))))
    if rms > MAX_CALIBRATION_RMS_PX:
        raise RuntimeError(f"the table markers fit the camera to {rms:.1f} px RMS (over {MAX_CALIBRATION_RMS_PX} px): "
                           "check camera_matrix, dist_coeffs, frame_size and the table markers' poses and size")
    return np.linalg.inv(_transform(rvec, tvec)), rms


def _transform(rvec, tvec) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = cv2.Rodrigues(np.asarray(rvec, float))[0], np.ravel(tvec)
    return t


def object_pose(corners: np.ndarray, marker: ObjectMarker, task_from_camera: np.ndarray,
                config: TrackerConfig) -> np.ndarray:
    """One object's (x, y, z, yaw) in the task frame from its marker's four corner pixels."""
    k, dist = np.asarray(config.camera_matrix, float), np.asarray(config.dist_coeffs, float)
    if marker.height_m is not None:
        # Each corner's ray through the lens, met with the marker's plane: no depth to estimate.
        rays = np.c_[cv2.undistortPoints(corners.reshape(-1, 1, 2), k, dist).reshape(-1, 2), np.ones(4)]
        rays = rays @ task_from_camera[:3, :3].T
        origin = task_from_camera[:3, 3]
        points = origin + rays * ((marker.height_m - origin[2]) / rays[:, 2])[:, None]
        position = points.mean(0)  # a square's corners average to its centre, in its own plane
        x_axis = (points[1] - points[0]) + (points[2] - points[3])  # top and bottom edges, left to right
    else:
        # Solved alone, a small marker has two poses that fit about as well, one of them tilted by 10–50°
        # (1 in 12 at 0.1 px of corner noise): keep the more upright, as the objects stand.
        _, rvecs, tvecs, _ = cv2.solvePnPGeneric(_square(marker.size_m), corners, k, dist,
                                                 flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not len(rvecs):
            raise RuntimeError(f"cannot solve object marker {marker.id}'s pose")
        poses = [task_from_camera @ _transform(r, t) for r, t in zip(rvecs, tvecs)]
        task_from_marker = max(poses, key=lambda t: t[2, 2])
        # Only the yaw of the rotation is used: the tilt left is still a degree or two, and through a 25 mm
        # offset that would be mm.
        position, x_axis = task_from_marker[:3, 3], task_from_marker[:3, 0]
    yaw = np.arctan2(x_axis[1], x_axis[0])
    centre = position + _rot_z(yaw) @ np.asarray(marker.offset_m)
    yaw += np.deg2rad(marker.yaw_offset_deg)
    return np.array([*centre, np.pi - np.mod(np.pi - yaw, 2 * np.pi)])


class ObjectTracker:
    """The objects' poses from an overhead camera: call it once a control step (`objects(tcp, tracker)` as
    ControlLoop takes it; both arguments are ignored). Opening it locates the camera and, unless
    require_objects is False, finds every object's marker, so a run that cannot track stops before it
    starts. A marker not seen (or seen twice) keeps its last pose for up to max_missed calls; longer, or
    never seen, is a RuntimeError, which stops the loop with its log."""

    def __init__(self, capture, config: TrackerConfig, require_objects: bool = True):
        self.capture, self.config = capture, config
        self.detect = Detector(config.dictionary)
        seen, doubled = [], set()
        for _ in range(config.calibration_frames):
            seen.append(self.detect(self._frame()))
            doubled |= self.detect.duplicates
            if doubled & set(config.table_markers):
                raise RuntimeError(f"table marker(s) {sorted(doubled & set(config.table_markers))} seen twice in one "
                                   "frame: print each id once")
        self.task_from_camera, self.calibration_rms_px = locate_camera(seen, config)
        self.last = [None] * len(config.objects)
        self.missed = [0] * len(config.objects)
        for i, marker in enumerate(config.objects):
            found = [s[marker.id] for s in seen if marker.id in s]
            if found:
                self.last[i] = object_pose(found[-1], marker, self.task_from_camera, config)
        unseen = [m.id for m, last in zip(config.objects, self.last) if last is None]
        if unseen and require_objects:
            twice = f" ({sorted(doubled & set(unseen))} seen twice)" if doubled & set(unseen) else ""
            raise RuntimeError(f"the overhead camera does not see object marker(s) {unseen}{twice}: place the "
                               "objects in view first")

    @classmethod
    def open(cls, config: TrackerConfig, require_objects: bool = True, background: bool = False) -> "ObjectTracker":
        """With background, the camera is read on its own thread (camera.BackgroundCapture), as in a run."""
        capture = camera_lib.open_capture(config.camera, config.frame_size, background, config.camera_name)
        try:
            return cls(capture, config, require_objects)
        except BaseException:
            capture.release()
            raise

    def _frame(self) -> np.ndarray:
        return camera_lib.fresh_frame(self.capture, self.config.frame_size, self.config.camera_name)

    def __call__(self, tcp_task=None, goal_tracker=None) -> np.ndarray:
        seen = self.detect(self._frame())
        for i, marker in enumerate(self.config.objects):
            if marker.id in seen:
                self.last[i] = object_pose(seen[marker.id], marker, self.task_from_camera, self.config)
                self.missed[i] = 0
                continue
            self.missed[i] += 1
            if self.last[i] is None or self.missed[i] > self.config.max_missed:
                twice = " (seen twice)" if marker.id in self.detect.duplicates else ""
                raise RuntimeError(f"the overhead camera has not seen object marker {marker.id}{twice} for "
                                   f"{self.missed[i]} frame(s)" + ("" if self.last[i] is not None else ", nor ever"))
        return np.stack(self.last)

    def close(self):
        self.capture.release()
