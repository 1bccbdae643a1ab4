"""Reuse of what the twin computed for an unchanged true state (CPU profile of ``bridge-sim``).

Profiling ``octscan bridge-sim`` at rest (a backend subscribed, no commands: the robot holds)
showed most of its CPU redoing the same work: every 33 ms the camera thread rendered and
JPEG-encoded the same image (about 15 ms of CPU a frame), and the joint, camera and OCT threads
recomputed the same ground truth 180 times a second. Both are pure functions of the true
configuration and of parameters fixed for the simulator's life, so they are kept here, keyed on
the exact inputs, and recomputed as soon as any input changes (the bytes of a float array: no
tolerance, so a moving robot is rendered every frame exactly as before).

A frame is reused only when the render draws no random numbers (no sensor noise, no random
glints): otherwise a skipped render would also skip the generator's draws and change the later
frames. The B-scan always draws speckle and noise, so it is synthesized every time.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from octscan.twin.endoscope_render import RenderSettings
from octscan.types import FloatArray


def encode_image(image: np.ndarray, encoding: str, jpeg_quality: int = 90) -> bytes:
    """The bytes of an image as the protocol's ``encoding`` names it (raw rows, JPEG or PNG)."""
    if encoding in ("bgr8", "mono8"):
        return image.tobytes()
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if encoding == "jpeg" else []
    ok, buf = cv2.imencode(".jpg" if encoding == "jpeg" else ".png", image, params)
    if not ok:
        raise RuntimeError(f"OpenCV could not encode a {encoding} image")
    return bytes(buf.tobytes())


def render_is_deterministic(settings: RenderSettings) -> bool:
    """Whether ``render_endoscope`` draws nothing from its generator with these settings."""
    random_glints = settings.glints and settings.random_glint_count > 0
    return settings.noise_sigma_dn == 0 and not random_glints


def array_key(*arrays: FloatArray) -> tuple[bytes, ...]:
    """An exact key of float arrays (their bytes)."""
    return tuple(np.ascontiguousarray(a, dtype=float).tobytes() for a in arrays)


@dataclass(frozen=True)
class EncodedFrame:
    """A rendered and encoded endoscope image and what the truth takes from it."""

    data: bytes
    width_px: int
    height_px: int
    marker_visible_fraction: FloatArray


class LastValue:
    """The last value computed and its key: one entry, thread-safe (several threads read it)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._key: Any = None
        self._value: Any = None

    def get(self, key: Any) -> Any:
        """The value stored for ``key``, or None."""
        with self._lock:
            return self._value if self._key == key else None

    def put(self, key: Any, value: Any) -> None:
        with self._lock:
            self._key, self._value = key, value
