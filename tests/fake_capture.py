"""cv2.VideoCapture over a list of frames, for the camera code's tests (no device)."""


class Capture:
    """read() gives the frames in turn, the last one repeating; grab() drops nothing (a camera whose
    buffered frame is already the newest); release() is recorded."""

    def __init__(self, frames):
        self.frames, self.reads, self.released = list(frames), 0, False

    def isOpened(self):
        return True

    def set(self, *args):
        return True

    def grab(self):
        return True

    def read(self):
        frame = self.frames[min(self.reads, len(self.frames) - 1)]
        self.reads += 1
        return True, (None if frame is None else frame.copy())

    def release(self):
        self.released = True
