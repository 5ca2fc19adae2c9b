"""``sonoptic reproduce``: the results.json interface, the report, and two rigs and waters of
our own end to end with IoU."""

from __future__ import annotations

import dataclasses
import json

import pytest

from sonoptic.sim import WATER_PRESETS, PhantomPose, Rig, Scene, Water
from sonoptic.sim.scene import Camera, Mount

#: A water of our own: a harbour, greener and hazier than the tank, not as bad as "turbid".
HARBOUR = Water(attenuation_per_m_rgb=(0.70, 0.20, 0.30), backscatter_per_m_rgb=(0.40, 0.22,
                                                                                   0.28),
                veiling_light_rgb=(0.03, 0.32, 0.24), downwelling_per_m_rgb=(0.6, 0.15, 0.25),
                forward_scatter_mrad_per_m=1.0, volume_backscatter=0.004,
                sound_speed_mps=1505.0)

POSES = [PhantomPose(depth_m=z, distance_m=d, rotation_deg=a)
         for z, d, a in ((2.0, 4.5, 0.0), (2.0, 4.5, -30.0), (2.0, 4.5, 45.0),
                         (2.2, 5.0, 15.0), (2.2, 5.0, -45.0), (2.2, 5.5, 0.0),
                         (2.2, 5.5, 30.0), (2.2, 5.0, -15.0))]


def _check_keys(res):
    for key in ("uiqm", "uciqe", "uiqm_article", "uciqe_article"):
        d = res[key]
        assert set(d) >= {"convention", "before", "after"}
        assert set(d["before"]) >= {"mean", "sd"} and set(d["after"]) >= {"mean", "sd"}
    assert res["uiqm"]["convention"] == "sonoptic"
    assert res["uiqm_article"]["convention"] == "xueleichen"
    assert set(res["cnr"]) >= {"before", "after"}
    for key in ("iou", "iou_article_method"):
        assert set(res[key]) >= {"method", "mean", "rows"}
        for r in res[key]["rows"]:
            assert set(r) >= {"distance_m", "camera", "iou"}
    assert res["iou"]["method"] == "stereo" and res["iou_article_method"]["method"] == "article"
    assert "camera_to_sonar" in res["calibration"]


def test_reproduce_writes_results_and_report(tmp_path, capsys):
    from sonoptic.cli import main

    poses = tmp_path / "poses.yaml"
    poses.write_text("- {depth_m: 2.2, distance_m: 5.0, rotation_deg: 0}\n"
                     "- {depth_m: 2.0, distance_m: 4.5, rotation_deg: 30}\n"
                     "- {depth_m: 2.2, distance_m: 6.0, rotation_deg: 0}\n"
                     "- {depth_m: 2.2, distance_m: 5.5, rotation_deg: -30}\n")
    out = tmp_path / "rep"
    assert main(["reproduce", "--out", str(out), "--poses", str(poses), "--size", "640x360",
                 "--no-bar", "--corners", "picked", "--seed", "2"]) == 0
    res = json.loads((out / "results.json").read_text())
    _check_keys(res)
    assert res["uiqm_article"]["after"]["mean"] > res["uiqm_article"]["before"]["mean"]
    assert res["cnr"]["after"]["mean"] > res["cnr"]["before"]["mean"]
    assert {r["distance_m"] for r in res["iou"]["rows"]} == {4.5, 5.0, 5.5, 6.0}
    html = (out / "report.html").read_text()
    assert "Table 4" in html and "<svg" in html and "0.75" in html
    figs = res["figures"]
    assert figs and all((out / "figures" / f).exists() for d in figs.values() for f in d.values())
    assert "IoU stereo" in capsys.readouterr().out


def _rig_wide() -> Rig:
    base = Rig()
    cams = tuple(dataclasses.replace(c, mount=Mount((x, 0.05, 0.10), 0.0, -12.0, 0.0))
                 for c, x in zip(base.cameras, (-0.45, 0.45), strict=True))
    return dataclasses.replace(base, cameras=cams)


def _rig_toe_in() -> Rig:
    base = Rig()
    cams = (Camera(name="camera1", fx=1300.0, fy=1300.0, mount=Mount((-0.25, 0.0, 0.0), -2.0,
                                                                     -18.0, 0.0)),
            Camera(name="camera2", fx=1310.0, fy=1305.0, cx=955.0, cy=542.0,
                   distortion=(0.08, -0.04, 0.0, 0.0, 0.0),
                   mount=Mount((0.25, 0.0, 0.0), 2.0, -18.0, 0.0)))
    sonar = dataclasses.replace(base.sonar, mount=Mount((0.0, 0.02, 0.22), 0.0, -20.0, 0.0))
    return dataclasses.replace(base, cameras=cams, sonar=sonar)


@pytest.mark.slow
@pytest.mark.parametrize("rig, water, floor", [(_rig_wide, WATER_PRESETS["clear"], 0.85),
                                                (_rig_toe_in, HARBOUR, 0.5)],
                         ids=["wide-clear", "toe_in-harbour"])
def test_own_rigs_and_waters_end_to_end(tmp_path, rig, water, floor):
    from sonoptic.reproduce import reproduce

    scene = Scene(water=water, rig=rig())
    res = reproduce(tmp_path, scene=scene, poses=POSES, camera_size=(640, 360), bar=False,
                    figures=False, corners="picked", methods=("stereo", "article", "plane"))
    _check_keys(res)
    err = res["calibration"]["camera_to_sonar"]["camera1"]["error"]
    assert err["translation_m"] < 0.05
    assert res["iou_article_method"]["mean"] is not None
    # stereo fusion comes close to knowing the phantom's plane under the same calibration
    plane = res["iou_by_calibration"]["picked"]["plane"]
    assert res["iou"]["mean"] > max(floor, 0.85 * plane), (res["iou"]["mean"], plane)
    assert res["iou_by_calibration"]["truth"]["plane"] > 0.9
