"""A live frame generator: the phantom moving in the tank, lights and servo tilt changing.

:class:`LiveSimulator` produces time-stamped :class:`LiveFrame` objects (both camera
images, a sonar ping, ground-truth masks and the phantom pose) at a requested rate, for
live views and recording code to run on without hardware. It uses the renderers' live
mode (``fast=True`` of :func:`~sonoptic.sim.optical.render_camera` and
:func:`~sonoptic.sim.sonar.render_sonar`): the same physics as the dataset renders
(``sonoptic simulate``, which stay bit-for-bit as they were), but everything that
depends only on the rig pose, tilt, lights and water is cached (rays, tank-box hits,
the encoded background, the empty tank's beamformed sonar echo), only the phantom is
re-rendered (camera: its box, sharp terms at 1/2 and smooth terms at 1/8 resolution;
sonar: its window of range bins and beams, 8 elevation rays per beam), and speckle /
noise are pre-computed fields read at random offsets. A 1280x720 frame set takes
~25-40 ms on the shared 2-core machine (``benchmarks/bench_sim_live.py``); the first
frame after a servo or light change rebuilds the caches (~0.4 s at 1280x720). With
``workers`` > 1 the two cameras and the sonar render in parallel threads.

Motion (default :func:`default_motion`): the phantom sweeps between 4.5 and 6 m and
turns between -45 and +45 deg with periods of 40 s and 17 s, at 2.1 m depth. Controls
(:meth:`LiveSimulator.set_lights`, :meth:`LiveSimulator.set_tilt`) change the rig
between frames, like the operator's buttons.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sonoptic.sim.dataset import BASE_TIMESTAMP_NS
from sonoptic.sim.geometry import check_pose_in_tank, place_phantom
from sonoptic.sim.optical import render_camera
from sonoptic.sim.scene import Camera, PhantomPose, Rig, Scene
from sonoptic.sim.sonar import render_sonar
from sonoptic.sonar.frame import SonarFrame

__all__ = ["LiveFrame", "LiveSimulator", "default_motion"]


def default_motion(t_s: float) -> PhantomPose:
    """Phantom pose at time ``t_s``: distance 4.5..6 m (40 s period), rotation +-45 deg
    (17 s period), depth 2.1 m."""
    d = 5.25 - 0.75 * math.cos(2 * math.pi * t_s / 40.0)
    a = 45.0 * math.sin(2 * math.pi * t_s / 17.0)
    return PhantomPose(depth_m=2.1, distance_m=d, rotation_deg=a, name=f"live_t{t_s:.3f}")


@dataclass
class LiveFrame:
    """One live frame."""

    index: int
    timestamp_ns: int
    pose: PhantomPose
    images: dict[str, NDArray[np.uint8]]
    camera_masks: dict[str, NDArray[np.bool_]]
    sonar: SonarFrame
    sonar_mask: NDArray[np.bool_]
    rig: Rig


@lru_cache(maxsize=8)
def _scaled_cameras(cameras: tuple[Camera, ...], size: tuple[int, int]) -> tuple[Camera, ...]:
    return tuple(c.scaled(*size) for c in cameras)


class LiveSimulator:
    """Generate frames of the tank experiment in (simulated) real time.

    Parameters
    ----------
    scene : Scene, optional
        The scene (default :class:`~sonoptic.sim.scene.Scene`).
    camera_size : (width, height)
        Camera resolution (default 1280 x 720).
    fps : float
        Frame rate of the simulated clock (timestamps step by ``1 / fps``).
    motion : callable, optional
        ``t_s -> PhantomPose`` (default :func:`default_motion`).
    seed : int
        Random seed.
    n_elevation_samples : int
        Sonar elevation rays per beam (8 by default for speed).
    workers : int
        Render threads (cameras and sonar in parallel); 1 (default) renders serially
        (3 measured ~10 % faster on the loaded 2-core machine, 26 vs 29 ms).

    Examples
    --------
    >>> sim = LiveSimulator(camera_size=(320, 180))
    >>> frame = sim.next_frame()
    >>> sorted(frame.images)
    ['camera1', 'camera2']
    """

    def __init__(self, scene: Scene | None = None, *, camera_size: tuple[int, int] = (1280, 720),
                 fps: float = 25.0, motion: Callable[[float], PhantomPose] | None = None,
                 seed: int = 0, n_elevation_samples: int = 8, workers: int = 1) -> None:
        if fps <= 0:
            raise ValueError(f"fps must be > 0, got {fps!r}")
        self.scene = scene or Scene()
        self.camera_size = (int(camera_size[0]), int(camera_size[1]))
        self.fps = float(fps)
        self.motion = motion or default_motion
        self.n_elevation_samples = int(n_elevation_samples)
        if int(seed) < 0:
            raise ValueError(f"seed must be >= 0, got {seed!r}")
        self.seed = int(seed)
        self._index = 0
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=workers) if workers > 1 else None

    # ----------------------------------------------------------------- controls
    @property
    def rig(self) -> Rig:
        """The rig as it is now (lights and tilts included)."""
        return self.scene.rig

    def set_lights(self, *, on: bool | None = None, intensity: float | None = None) -> None:
        """Switch and/or dim every light (intensity 0..1)."""
        with self._lock:
            self.scene = dataclasses.replace(self.scene,
                                             rig=self.scene.rig.with_lights(on=on,
                                                                            intensity=intensity))

    def set_tilt(self, sensor: str, tilt_deg: float) -> None:
        """Servo tilt of one sensor (camera name, sonar name or ``"all"``), +-45 deg."""
        with self._lock:
            self.scene = dataclasses.replace(self.scene,
                                             rig=self.scene.rig.with_tilt(sensor, tilt_deg))

    def close(self) -> None:
        """Stop the render threads."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __enter__(self) -> LiveSimulator:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ----------------------------------------------------------------- frames
    def frame_at(self, t_s: float, *, index: int | None = None) -> LiveFrame:
        """Render the frame of simulated time ``t_s`` (seconds since the start).

        ``index`` (default ``round(t_s * fps)``) labels the frame and, with the seed,
        selects its noise, so the same call gives the same frame; the clock of
        :meth:`next_frame` is not advanced.
        """
        with self._lock:
            scene = self.scene
        # the random streams depend only on (seed, frame index), not on call history
        idx = int(round(t_s * self.fps)) if index is None else int(index)
        seeds = np.random.SeedSequence([self.seed, max(idx, 0)]).generate_state(
            len(scene.rig.cameras) + 1, dtype=np.uint64) >> np.uint64(1)
        pose = self.motion(t_s)
        placement = place_phantom(scene.phantom, pose, scene.rig)
        check_pose_in_tank(placement, scene.tank, key="motion")
        stamp = BASE_TIMESTAMP_NS + int(round(t_s * 1e9))
        cams = _scaled_cameras(scene.rig.cameras, self.camera_size)

        def cam_job(k: int) -> Any:
            return render_camera(cams[k], scene.rig, scene.tank, scene.water, placement,
                                 rng=int(seeds[k]), fast=True)

        def sonar_job() -> Any:
            return render_sonar(scene.rig.sonar, scene.rig, scene.tank, scene.water, placement,
                                rng=int(seeds[-1]), fast=True, timestamp_ns=stamp,
                                n_elevation_samples=self.n_elevation_samples)

        if self._pool is not None:
            fs = self._pool.submit(sonar_job)
            fc = [self._pool.submit(cam_job, k) for k in range(len(cams))]
            cam_r = [f.result() for f in fc]
            son = fs.result()
        else:
            cam_r = [cam_job(k) for k in range(len(cams))]
            son = sonar_job()
        return LiveFrame(idx, stamp, pose, {c.name: r.image for c, r in zip(cams, cam_r,
                                                                             strict=True)},
                         {c.name: r.mask for c, r in zip(cams, cam_r, strict=True)},
                         son.frame, son.mask, scene.rig)

    def next_frame(self) -> LiveFrame:
        """The next frame on the simulated clock (``index / fps`` seconds)."""
        with self._lock:
            idx = self._index
            self._index += 1
        return self.frame_at(idx / self.fps, index=idx)

    def frames(self, n: int | None = None, *, realtime: bool = False) -> Iterator[LiveFrame]:
        """Yield ``n`` frames (forever when ``None``); ``realtime`` paces them at ``fps``."""
        start = time.perf_counter()
        k = 0
        while n is None or k < n:
            fr = self.next_frame()
            if realtime:
                delay = start + (k + 1) / self.fps - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            yield fr
            k += 1
