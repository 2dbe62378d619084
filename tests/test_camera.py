"""The real camera's preprocessing (crop, 128² area resize, adaptive mean threshold) on synthetic frames."""
from __future__ import annotations

import numpy as np
import pytest

from bitouch_mjx.deploy import camera


def frame_with_square(x, y, side=10, level=255, background=0):
    frame = np.full((480, 640), background, np.uint8)
    frame[y:y + side, x:x + side] = level
    return frame


def test_a_pin_inside_the_crop_lands_where_the_crop_and_scale_put_it():
    # The crop's centre is frame (320, 265); a 10-pixel square there spans crop pixels 155-165, which the
    # 320 → 128 resize (÷ 2.5) maps to 62-66. The threshold keeps what is 30 grey levels above its 11 × 11
    # neighbourhood's mean: the square, not the black around it.
    image = camera.preprocess(frame_with_square(315, 260))
    assert image.shape == (128, 128) and image.dtype == np.float32
    assert set(np.unique(image)) == {0.0, 1.0}
    rows, cols = np.nonzero(image)
    assert rows.min() >= 61 and rows.max() <= 67 and cols.min() >= 61 and cols.max() <= 67
    assert image[63:66, 63:66].all()


def test_what_lies_outside_the_crop_is_not_seen():
    assert not camera.preprocess(frame_with_square(40, 40)).any()  # left of x0 = 160 and above y0 = 105
    assert not camera.preprocess(frame_with_square(500, 300)).any()  # right of x1 = 480


def test_a_uniform_frame_is_all_below_the_threshold():
    # every pixel equals its neighbourhood's mean, and C = -30 asks for 30 levels above it
    assert not camera.preprocess(np.full((480, 640), 200, np.uint8)).any()
    # a square only 20 levels brighter than the background stays below it too
    assert not camera.preprocess(frame_with_square(315, 260, level=120, background=100)).any()


def test_a_colour_frame_gives_what_its_gray_version_gives():
    gray = frame_with_square(300, 250, side=14)
    bgr = np.repeat(gray[..., None], 3, axis=-1)
    np.testing.assert_array_equal(camera.preprocess(bgr), camera.preprocess(gray))


def test_bad_frames_and_sources_are_refused():
    with pytest.raises(ValueError, match="8-bit"):
        camera.preprocess(np.zeros((480, 640), np.float32))
    with pytest.raises(ValueError, match="does not fit a frame of 320×240"):
        camera.preprocess(np.zeros((240, 320), np.uint8))
    with pytest.raises(RuntimeError, match="cannot open camera '/nonexistent/video.mp4'"):
        camera.TactileCamera("/nonexistent/video.mp4")
    with pytest.raises(RuntimeError, match="cannot open arm2's TacTip"):
        camera.TactileCamera("/nonexistent/video.mp4", name="arm2's TacTip")


class _FakeCapture:
    def __init__(self, frames):
        self.frames, self.grabbed = list(frames), 0

    def grab(self):
        self.grabbed += 1
        self.frames.pop(0)
        return True

    def read(self):
        return True, self.frames.pop(0)


def test_the_camera_drops_the_buffered_frame_and_checks_the_resolution():
    cam = camera.TactileCamera.__new__(camera.TactileCamera)  # no device: a fake capture
    cam.config, cam.name = camera.CameraConfig(), "arm1's TacTip"
    stale, fresh = frame_with_square(40, 40), frame_with_square(315, 260)
    cam.capture = _FakeCapture([stale, fresh])
    np.testing.assert_array_equal(cam.read(), camera.preprocess(fresh))
    assert cam.capture.grabbed == 1
    cam.capture = _FakeCapture([stale, np.zeros((720, 1280, 3), np.uint8)])
    with pytest.raises(RuntimeError, match="arm1's TacTip gives 1280×720 frames, not 640×480"):
        cam.read()


class _NumberedCamera:
    """Frames numbered 0, 1, ... every period_s; read() waits for the next; fails after `fail_after`."""

    def __init__(self, period_s=0.01, fail_after=None):
        self.period_s, self.fail_after, self.count, self.released = period_s, fail_after, 0, False

    def read(self):
        import time

        time.sleep(self.period_s)
        if self.fail_after is not None and self.count >= self.fail_after:
            return False, None
        self.count += 1
        return True, np.full((480, 640), (self.count - 1) % 256, np.uint8)

    def release(self):
        self.released = True


def test_a_background_capture_gives_the_newest_frame_and_never_one_twice():
    import time

    source = _NumberedCamera()
    capture = camera.BackgroundCapture(source)
    time.sleep(0.15)  # some 15 frames delivered meanwhile; a plain capture would give the first
    ok, first = capture.read()
    assert ok and first[0, 0] >= 5
    _, second = capture.read()  # waits for the next frame rather than repeat this one
    assert second[0, 0] > first[0, 0]
    frame = camera.fresh_frame(capture, (640, 480))
    assert frame[0, 0] > second[0, 0]
    capture.release()
    assert source.released and not capture._thread.is_alive()


def test_a_frame_handed_over_is_not_the_cameras_own_buffer():
    import time

    class Reusing(_NumberedCamera):  # fills one array again and again, as some backends do
        buffer = np.zeros((480, 640), np.uint8)

        def read(self):
            ok, frame = super().read()
            self.buffer[:] = frame
            return ok, self.buffer

    capture = camera.BackgroundCapture(Reusing())
    _, frame = capture.read()
    seen = int(frame[0, 0])
    time.sleep(0.05)  # five more frames into the camera's buffer
    assert int(frame[0, 0]) == seen
    capture.release()


def test_a_stalled_camera_is_released_only_when_its_read_returns():
    import time

    stalled = camera.BackgroundCapture(_NumberedCamera(period_s=0.3), timeout_s=0.05)
    stalled.release()
    assert not stalled.capture.released
    time.sleep(0.6)
    assert stalled.capture.released and not stalled._thread.is_alive()


def test_a_background_capture_reports_a_failed_or_silent_camera_as_no_frame_and_says_which():
    capture = camera.BackgroundCapture(_NumberedCamera(fail_after=2))
    assert capture.read()[0] and capture.read()[0]
    with pytest.raises(RuntimeError, match="^arm2's TacTip gave no frame: its read failed"):
        camera.fresh_frame(capture, (640, 480), "arm2's TacTip")
    capture.release()

    class Raising(_NumberedCamera):
        def read(self):
            raise OSError("VIDIOC_DQBUF: No such device")

    raising = camera.BackgroundCapture(Raising())
    with pytest.raises(RuntimeError, match="gave no frame: its read raised OSError: VIDIOC_DQBUF: No such device"):
        camera.fresh_frame(raising, (640, 480))
    raising.release()
    assert raising.failure.startswith("its read raised")  # release() does not overwrite it
    silent = camera.BackgroundCapture(_NumberedCamera(period_s=5.0), timeout_s=0.05)
    assert silent.read() == (False, None)  # nothing within its timeout
    with pytest.raises(RuntimeError, match="^the camera gave no frame: none within 0.05 s$"):
        camera.fresh_frame(silent, (640, 480))
    assert silent.failure is None  # still running: a slow camera, not a failed one
    silent.release()  # waits timeout_s for the read in progress; the thread closes the camera once it returns,
    assert not silent.capture.released  # never during the read
