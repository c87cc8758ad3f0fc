"""A task on one CPU runs OpenCV in its own thread only (``storage.allocator.opencv_threads``):
OpenCV's pool otherwise has a thread per core of the machine, whatever the task was given."""

import cv2

from gpnet_datagen.storage.allocator import opencv_threads


def test_opencv_runs_on_the_count_asked_and_the_old_count_comes_back():
    before = cv2.getNumThreads()
    try:
        assert opencv_threads(1) == before
        assert cv2.getNumThreads() == 1
        assert opencv_threads(before) == 1
        assert cv2.getNumThreads() == before
    finally:
        cv2.setNumThreads(before)
