"""Fusion: the live step with cached maps, map building, stereo, and fused video.

Cases of the issue: a 1080p camera into a 1000 x 1800 fan (768 beams x 1500 bins over
130 deg, 0.5-10 m) with cached maps -- the per-frame work is one ``cv2.remap`` of the
camera into the fan's covered box plus a masked blend; and a fused video from a
recording (a ROS 2 bag of 1080p camera images and sonar pings) at >= 15 frames/s.
Medians; no timed assertions.
"""

from __future__ import annotations

import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import median_ms, print_table  # noqa: E402
from sonoptic.calibration.io import save_rig_calibration  # noqa: E402
from sonoptic.calibration.truth import rig_calibration_from_truth  # noqa: E402
from sonoptic.fusion import ScenePlane, fuse_into_fan, fusion_maps  # noqa: E402
from sonoptic.fusion.fuser import Fuser  # noqa: E402
from sonoptic.sim import (  # noqa: E402
    PhantomPose,
    Scene,
    place_phantom,
    simulate_pose,
    sonar_pose,
)
from sonoptic.sonar.fan import fan_geometry, render  # noqa: E402


def main() -> None:
    scene = Scene()
    pose = PhantomPose(depth_m=2.2, distance_m=5.0, rotation_deg=15.0)
    fr = simulate_pose(scene, pose, index=1)
    calib = rig_calibration_from_truth(fr)
    cam = calib.camera("camera1")
    img = fr.images["camera1"]
    geo = fan_geometry(fr.sonar.bearings_rad, fr.sonar.ranges_m, height=1000)
    fan = render(fr.sonar, height=1000)
    pl = place_phantom(scene.phantom, pose, scene.rig)
    sp = sonar_pose(scene.rig)
    phantom = ScenePlane.from_point_normal(sp.to_sensor(pl.centre), sp.rotation.T @ pl.n)
    floor = ScenePlane(np.array([0.0, 0.0, 1.0]), -1.7)  # a seabed 1.7 m below the sonar
    half = math.radians(10)
    rows: list[tuple[str, float, str]] = []
    out = fan.copy()
    for name, kw in (("phantom plane", {"method": "plane", "plane": phantom}),
                     ("seabed plane", {"method": "plane", "plane": floor})):
        t0 = time.perf_counter()
        m = fusion_maps(geo, cam, half_aperture_rad=half, **kw)
        build = (time.perf_counter() - t0) * 1e3
        ms = median_ms(lambda m=m: fuse_into_fan(img, fan, m, out=out), repeat=50)
        rows.append((f"live step, {name} (1 remap + blend)", ms,
                     f"fan {geo.shape[1]}x{geo.shape[0]}, covered {m.coverage * 100:.1f} % "
                     f"of the fan, box {m.roi[1] - m.roi[0]}x{m.roi[3] - m.roi[2]}"))
        rows.append((f"maps build, {name}", build, "once per geometry + calibration + plane"))
    ms = median_ms(lambda: render(fr.sonar, height=1000), repeat=30)
    rows.append(("sonar fan render (cached maps)", ms, "the picture fusion draws on"))
    t0 = time.perf_counter()
    arc = fusion_maps(geo, cam, method="arc", n_arc=16, half_aperture_rad=half)
    rows.append(("maps build, arc (16 samples)", (time.perf_counter() - t0) * 1e3, ""))
    rows.append(("step, arc (16 remaps, weighted)",
                 median_ms(lambda: fuse_into_fan(img, fan, arc, out=out), repeat=10),
                 f"covered {arc.coverage * 100:.1f} %"))
    fuser = Fuser(calib, method="stereo")
    rows.append(("stereo plane fit (SGBM at 960x540 + RANSAC)",
                 median_ms(lambda: fuser.fit_stereo(fr.images, fr.sonar), repeat=5, warmup=1),
                 "per refit"))
    rows.append(("Fuser.fuse, 2 cameras, plane cached",
                 median_ms(lambda: Fuser(calib, method="plane", plane=phantom).fuse(
                     fr.images, fr.sonar), repeat=10), "incl. sonar render"))
    print_table("fusion (1080p camera, 1000 px fan)", rows)
    video(scene, calib)


def video(scene: Scene, calib: object) -> None:
    """A 120-frame ROS 2 bag of 1080p images and pings, fused to MP4 by the CLI."""
    from sonoptic.io.rosbag import BagWriter

    # a static scene: the same pose, new noise every frame
    frames = [simulate_pose(scene, PhantomPose(depth_m=2.2, distance_m=5.0,
                                               rotation_deg=10.0), index=k) for k in range(2)]
    n = 120
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        w = BagWriter(bag, storage="mcap")
        for k in range(n):
            f = frames[k % 2]
            t = 1_700_000_000_000_000_000 + k * 100_000_000
            for name, im in f.images.items():
                w.add_image(f"/{name}/image_raw", im, timestamp_ns=t + 2_000_000, frame_id=name)
            import dataclasses

            w.add_sonar("/sonar/image", dataclasses.replace(f.sonar, timestamp_ns=t),
                        frame_id="sonar")
        w.close()
        rig = Path(tmp) / "rig.yaml"
        save_rig_calibration(rig, rig_calibration_from_truth(frames[0]))
        exe = str(Path(sys.executable).with_name("sonoptic"))
        t0 = time.perf_counter()
        res = subprocess.run([exe, "fuse", "--calibration", str(rig), str(bag), "-o",
                              str(Path(tmp) / "fused.mp4"), "--no-bar"], capture_output=True,
                             text=True, check=False)
        wall = time.perf_counter() - t0
        if res.returncode != 0:
            print(res.stderr)
            return
        # the same loop in process, timed from the second frame (steady state)
        from sonoptic.calibration.io import load_rig_calibration
        from sonoptic.fusion.recording import VideoSink, open_recording, prefetch

        cal = load_rig_calibration(rig)
        fuser = Fuser(cal, method="stereo", stereo_every=30)
        sink = VideoSink(Path(tmp) / "fused2.mp4", 10.0)
        t1 = None
        for k, rf in enumerate(prefetch(iter(open_recording(bag, cal)))):
            sink.write(fuser.fuse(rf.images, rf.sonar).image)
            if k == 0:
                t1 = time.perf_counter()
        sink.close()
        assert t1 is not None
        steady = time.perf_counter() - t1
        print_table("fused video (sonoptic fuse RIG.yaml BAG -o fused.mp4)", [
            (f"{n} frames, 2 x 1080p + sonar, stereo every 30", wall * 1e3 / n,
             f"{n / wall:.1f} frames/s end to end incl. start-up ({wall:.1f} s)"),
            ("same, steady state (in process, after frame 1)", steady * 1e3 / (n - 1),
             f"{(n - 1) / steady:.1f} frames/s")])


if __name__ == "__main__":
    main()
