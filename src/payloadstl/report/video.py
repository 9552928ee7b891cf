"""Offscreen MP4 of a MuJoCo run, from a camera that follows the payload.

Needs an OpenGL backend for offscreen rendering: ``MUJOCO_GL=egl`` (Mesa, CPU) by
default, ``osmesa`` as the fallback; and imageio with its ffmpeg plugin
(``pip install 'payloadstl[mujoco]'``). Shadows are off in the generated scene, which
is what makes CPU rendering fast enough (docs/mujoco.md).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from payloadstl.errors import BackendUnavailable


def prepare_gl() -> None:
    """Choose the offscreen GL backend before mujoco is imported (egl unless set)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


class VideoRecorder:
    """Renders every ``1/fps`` s of simulated time into an MP4 file.

    Parameters
    ----------
    backend : MuJoCoBackend
    path : Path
    fps : float
    width, height : int
        Pixels (multiples of 16 keep ffmpeg from resizing).
    """

    def __init__(
        self, backend: Any, path: Path, fps: float = 10.0, width: int = 512, height: int = 288
    ) -> None:
        try:
            import imageio
        except ImportError:
            raise BackendUnavailable(
                "--video needs imageio and imageio-ffmpeg: pip install imageio imageio-ffmpeg "
                "(or pip install 'payloadstl[mujoco]')"
            ) from None
        mujoco = backend.mujoco
        try:
            self.renderer = mujoco.Renderer(backend.model, height, width)
        except Exception as exc:
            raise BackendUnavailable(
                "no OpenGL backend for offscreen rendering "
                f"(MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {exc}. "
                "Install Mesa EGL (Debian: libegl1) or OSMesa (libosmesa6) and set MUJOCO_GL=egl or osmesa"
            ) from None
        self.backend = backend
        self.path = Path(path)
        self.period = 1.0 / fps
        self.next_t = 0.0
        self.frames = 0
        self.camera = "follow"
        try:
            self.writer = imageio.get_writer(str(self.path), fps=fps, codec="libx264", quality=6)
        except Exception as exc:
            self.renderer.close()
            raise BackendUnavailable(f"cannot write MP4 (imageio-ffmpeg missing?): {exc}") from None

    def __call__(self, t: float, data: Any) -> None:
        if t + 1e-9 < self.next_t:
            return
        self.next_t += self.period
        self.renderer.update_scene(data, camera=self.camera)
        self.writer.append_data(self.renderer.render())
        self.frames += 1

    def close(self) -> None:
        """Finish the file and free the renderer."""
        self.writer.close()
        self.renderer.close()
