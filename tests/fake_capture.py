"""cv2.VideoCapture over a list of frames, for the camera code's tests (no device)."""
import time


class Capture:
    """read() gives the frames in turn, the last one repeating, each period_s after the last (a camera's
    frame rate, which a background reader needs not to spin); grab() drops nothing (a camera whose buffered
    frame is already the newest); release() is recorded."""

    def __init__(self, frames, period_s: float = 0.0):
        self.frames, self.reads, self.released, self.period_s = list(frames), 0, False, period_s

    def isOpened(self):
        return True

    def set(self, *args):
        return True

    def grab(self):
        return True

    def read(self):
        time.sleep(self.period_s)
        frame = self.frames[min(self.reads, len(self.frames) - 1)]
        self.reads += 1
        return True, (None if frame is None else frame.copy())

    def release(self):
        self.released = True
