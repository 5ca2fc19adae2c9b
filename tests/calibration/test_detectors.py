"""Automatic corners: optical (raw, enhanced, rotated, turbid, another layout), sonar tables,
hand-picked points files."""

from __future__ import annotations

import numpy as np
import pytest

from sonoptic.calibration import CalibrationError
from sonoptic.calibration.optical_corners import detect_optical_corners
from sonoptic.calibration.phantom import TargetModel
from sonoptic.calibration.points import read_points
from sonoptic.calibration.sonar_corners import detect_sonar_corners
from sonoptic.sim import Phantom, PhantomPose, Scene, corner_table, place_phantom, simulate_pose
from sonoptic.sim.scene import WATER_PRESETS, Rig, Water

SIZE = (1280, 720)


def _score(fr, res, cam="camera1"):
    d = res.as_dict()
    vis = [c for c in fr.truth["corners"] if c["optical"] and c["cameras"][cam]["visible"]]
    inner = [c for c in vis if c["id"][0] == "n" and c["id"][1] in "123" and c["id"][2] in "123"]
    err = {c["id"]: float(np.linalg.norm(d[c["id"]] - np.asarray(c["cameras"][cam]["uv"])))
           for c in vis if c["id"] in d}
    return vis, inner, err


@pytest.fixture(scope="module")
def frames():
    scene = Scene()
    poses = [PhantomPose(depth_m=2.0, distance_m=4.5, rotation_deg=0.0),
             PhantomPose(depth_m=2.2, distance_m=5.0, rotation_deg=45.0),
             PhantomPose(depth_m=2.2, distance_m=5.5, rotation_deg=-45.0)]
    return [simulate_pose(scene, p, index=i, seed=5, camera_size=SIZE, n_elevation_samples=8)
            for i, p in enumerate(poses)]


def test_target_model_matches_the_simulator_corner_table():
    ph = Phantom()
    table = corner_table(place_phantom(ph, PhantomPose(), Rig()))
    model = TargetModel(ph)
    assert [c for c, _, _ in model.corner_nodes()] == [c["id"] for c in table if c["optical"]]
    assert ([c for c, _, _ in model.corner_nodes(sonar=True)]
            == [c["id"] for c in table if c["sonar"]])
    uv = model.corner_uv()
    for c in table:
        if c["optical"]:
            assert np.allclose(uv[c["id"]], c["uv"])


def _all_ids(ph=None):
    return {c for c, _, _ in TargetModel(ph or Phantom()).corner_nodes()}


def _detect_both(fr):
    """Both cameras' detections of a simulated pose, each accounting for every corner:
    ``(errors against the truth, number of visible corners, [(camera, result, visible)])``."""
    errs, n_vis, out = [], 0, []
    for cam in ("camera1", "camera2"):
        res = detect_optical_corners(fr.images[cam])
        vis, _inner, err = _score(fr, res, cam)
        n_vis += len(vis)
        errs += list(err.values())
        assert set(res.missing) | set(res.outside) | set(res.ids) == _all_ids()
        out.append((cam, res, vis))
    return errs, n_vis, out


@pytest.mark.parametrize("k", [0, 1, 2])
def test_optical_corners_raw_frames(frames, k):
    fr = frames[k]
    res = detect_optical_corners(fr.images["camera1"])
    vis, inner, err = _score(fr, res)
    assert res.found
    # >= 95 % of the visible corners found, every one labelled right and sub-pixel
    # (border and frame corners too: they come from whole-edge line fits)
    assert len(err) >= 0.95 * len(vis)
    e = np.array(list(err.values()))
    assert e.max() < 1.5
    assert np.sqrt(np.mean(e ** 2)) <= 0.3
    assert all(c["id"] in err for c in inner)
    # every reported corner is visible; what is not found is reported, never guessed
    assert all(fr.truth["corners"][[c["id"] for c in fr.truth["corners"]].index(i)]
               ["cameras"]["camera1"]["visible"] for i in res.ids)
    assert set(res.missing) | set(res.outside) | set(res.ids) == _all_ids()
    assert not set(res.missing) & set(res.ids)
    assert np.all(res.sigma_px > 0) and np.all(res.sigma_px <= 0.6)


def _radial_scale_and_pulls(frames, **kw):
    """Least-squares scale ``k`` of (detected - truth) = k (truth - principal point) and
    the per-coordinate pulls (detected - truth) / sigma_px, over the fixture's frames."""
    xs, ys, pulls = [], [], []
    for fr in frames:
        res = detect_optical_corners(fr.images["camera1"], **kw)
        t = {c["id"]: np.asarray(c["cameras"]["camera1"]["uv"]) for c in fr.truth["corners"]}
        k_mat = np.asarray(fr.truth["sensors"]["camera1"]["K"])
        pp = k_mat[:2, 2]
        for cid, uv, sg in zip(res.ids, res.uv, res.sigma_px, strict=True):
            xs.append(t[cid] - pp)
            ys.append(uv - t[cid])
            pulls.append((uv - t[cid]) / sg)
    x, y = np.concatenate(xs), np.concatenate(ys)
    return float(x @ y / (x @ x)), np.concatenate(pulls)


def test_optical_corners_no_radial_bias_and_honest_sigma(frames):
    """Lens distortion curves the grid lines: straight lines fitted over the whole
    phantom pulled the corners towards the image centre (scale -0.06 %, which moved the
    calibrated principal point by 7-9 px). Parabolas in coordinates undistorted by the
    straightest-lines division model remove it (so does either alone), and ``sigma_px``
    matches the scatter against ground truth."""
    k, pulls = _radial_scale_and_pulls(frames)
    assert abs(k) < 3e-4
    assert np.mean(np.abs(pulls) < 2) >= 0.9
    assert np.mean(np.abs(pulls) < 1) <= 0.9  # not grossly inflated either (0.84 measured)
    k_line, _ = _radial_scale_and_pulls(frames, undistort=False, quadratic=False)
    # the straight-line fit shows the bias this test guards against (-4.0e-4 measured
    # with the blur-sized, every-line-averaged profiles; the default fit +1.4e-4)
    assert k_line < -3e-4
    for kw in ({"undistort": False}, {"quadratic": False}):
        k_alt, _ = _radial_scale_and_pulls(frames, **kw)
        assert abs(k_alt) < 3e-4


def test_optical_corner_hidden_locally_is_missing_not_predicted(frames):
    """A corner whose neighbourhood is covered is reported missing, although the
    homography through the others predicts it well."""
    fr = frames[0]
    img = fr.images["camera1"].copy()
    t = {c["id"]: np.asarray(c["cameras"]["camera1"]["uv"]) for c in fr.truth["corners"]}
    plate_px = float(np.linalg.norm(t["n12"] - t["n11"]))
    rr, cc = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    disc = (cc - t["n11"][0]) ** 2 + (rr - t["n11"][1]) ** 2 < (0.4 * plate_px) ** 2
    img[disc] = np.median(img[disc], axis=0).astype(np.uint8)
    res = detect_optical_corners(img)
    assert res.found
    assert "n11" in res.missing and "n11" not in res.ids
    assert len(res.ids) >= 20


def test_optical_corners_enhanced_frames(frames):
    """Enhanced frames: the corners are found (all but one of the fixture's 168 with
    ``min_snr=3``; the old 6 rejected the weaker edges of the noisier enhanced image and
    found 164) but at 0.5 px RMS against 0.18 px raw: the default enhancement's output
    auto-levels and tails move the edges (docs/calibration.md "Enhanced frames")."""
    from sonoptic.optical import enhance

    n_vis, errs = 0, []
    for fr in frames:
        for cam in ("camera1", "camera2"):
            res = detect_optical_corners(enhance(fr.images[cam]))
            vis, inner, err = _score(fr, res, cam)
            assert all(c["id"] in err for c in inner)
            n_vis += len(vis)
            errs += list(err.values())
    e = np.array(errs)
    assert len(e) >= 0.985 * n_vis  # 167 of 168
    assert np.sqrt(np.mean(e ** 2)) < 0.8  # 0.53
    assert e.max() < 3.0


def test_enhancement_without_its_output_tone_stages_keeps_the_edges(frames):
    """What moves the edges in enhanced frames is the final auto-levels and tails (one
    luma-driven change for all channels, which clips a bright plate's own channel):
    without them the rest of the enhancement
    (colour balance, gamma and unsharp inputs, pyramid fusion) leaves the corners
    within about 0.3 px RMS (0.32 here; 0.74 with them)."""
    from sonoptic.optical import enhance

    fr = frames[0]
    img = enhance(fr.images["camera1"], output_stretch_percent=0.0, output_tail_percent=0.0)
    res = detect_optical_corners(img)
    vis, _inner, err = _score(fr, res)
    assert len(err) >= 0.9 * len(vis)
    e = np.array(list(err.values()))
    assert np.sqrt(np.mean(e ** 2)) <= 0.45
    assert e.max() < 1.0


def test_optical_corners_clear_water_and_other_layout():
    # (turbid water: the low-contrast fallback, tests below and docs/calibration.md)
    ph = Phantom(layout=("GARB", "AAGR", "RBAA", "BGRA"))
    scene = Scene(water=WATER_PRESETS["clear"], phantom=ph)
    fr = simulate_pose(scene, PhantomPose(depth_m=2.0, distance_m=4.5, rotation_deg=-30.0),
                       seed=2, camera_size=SIZE, n_elevation_samples=8)
    res = detect_optical_corners(fr.images["camera2"], ph)
    vis, _inner, err = _score(fr, res, "camera2")
    assert len(err) >= 0.95 * len(vis)
    e = np.array(list(err.values()))
    assert e.max() < 1.5  # labelled from the new layout, not the default one
    assert np.sqrt(np.mean(e ** 2)) <= 0.3
    assert set(res.missing) | set(res.outside) | set(res.ids) == _all_ids(ph)


#: A harbour water (the rigs benchmark's): green, low contrast, forward scattering
#: 1 mrad/m -- an edge blur of 3-4 px at 5-5.5 m in a 960 x 540 frame, the frame band
#: (5 px) merged into one bump.
HARBOUR = Water(attenuation_per_m_rgb=(0.70, 0.20, 0.30),
                backscatter_per_m_rgb=(0.40, 0.22, 0.28),
                veiling_light_rgb=(0.03, 0.32, 0.24), downwelling_per_m_rgb=(0.6, 0.15, 0.25),
                forward_scatter_mrad_per_m=1.0, volume_backscatter=0.004,
                sound_speed_mps=1505.0)


def test_optical_corners_hazy_harbour_water():
    """Forward-scatter blur comparable to the frame band and the corner gaps: the band's
    known width, blur-sized windows and the grid's own homography keep the corners (the
    plate-sized windows found 73 % of them, one 4.1 px off)."""
    scene = Scene(water=HARBOUR)
    poses = {1: PhantomPose(depth_m=1.9, distance_m=5.0, rotation_deg=30.0),
             2: PhantomPose(depth_m=1.9, distance_m=5.5, rotation_deg=45.0),
             4: PhantomPose(depth_m=1.9, distance_m=5.0, rotation_deg=-30.0)}
    errs, n_vis, pulls = [], 0, []
    for k, pose in poses.items():
        fr = simulate_pose(scene, pose, index=k, seed=3, camera_size=(960, 540),
                           n_elevation_samples=8)
        e_k, n_k, dets = _detect_both(fr)
        errs += e_k
        n_vis += n_k
        for cam, res, vis in dets:
            truth = {c["id"]: np.asarray(c["cameras"][cam]["uv"]) for c in vis}
            pulls += [np.abs(uv - truth[cid]) / s
                      for cid, uv, s in zip(res.ids, res.uv, res.sigma_px, strict=True)
                      if cid in truth]
    e = np.asarray(errs)
    assert e.size >= 0.95 * n_vis
    assert e.max() < 2.0  # no corner reported where it is not (the old windows: 4.1 px)
    assert np.sqrt(np.mean(e ** 2)) <= 0.35
    # sigma_px honest in the haze too: the blur, a tenth of a plate here, adds scatter
    # the fits do not propagate (330 coordinates: 98.5 % within 2 sigma, unscaled 91.5 %)
    assert np.mean(np.concatenate(pulls) <= 2.0) >= 0.94


def test_optical_corners_cut_by_the_image_edge(frames):
    """Part of the phantom outside the image: those corners are ``outside`` or
    ``missing``; none is reported where the image holds no evidence."""
    fr = frames[1]
    img = fr.images["camera1"]
    t = {c["id"]: np.asarray(c["cameras"]["camera1"]["uv"]) for c in fr.truth["corners"]}
    x_cut = int(round(t["n03"][0] + 0.8 * (t["n04"][0] - t["n03"][0])))
    part = np.ascontiguousarray(img[:, :x_cut])
    res = detect_optical_corners(part)
    assert res.found and len(res.ids) >= 15
    assert {"n04", "f1", "f2"} <= set(res.outside)
    for cid, uv in res.as_dict().items():
        assert uv[0] < x_cut - 2
        assert np.linalg.norm(uv - t[cid]) < 1.5
    assert set(res.missing) | set(res.outside) | set(res.ids) == _all_ids()


def test_no_phantom_means_nothing_found():
    img = np.full((360, 640, 3), 90, np.uint8)
    res = detect_optical_corners(img)
    assert not res.found and not res.ids and res.missing
    with pytest.raises(CalibrationError, match="RGB"):
        detect_optical_corners(np.zeros((4, 4, 7), np.uint8))


def test_sonar_corners_do_not_depend_on_the_beam_order(frames):
    sf = frames[0].sonar
    a = detect_sonar_corners(sf)
    mirrored = sf.replace(intensity=np.ascontiguousarray(sf.intensity[:, ::-1]),
                          bearings_rad=sf.bearings_rad[::-1].copy(),
                          beam_widths_rad=None if sf.beam_widths_rad is None
                          else sf.beam_widths_rad[::-1].copy())
    b = detect_sonar_corners(mirrored)
    assert a.found == b.found
    if a.found:
        # the same corners up to the contour tracing's start point (well within sigma)
        assert a.ids == b.ids
        assert np.all(np.abs(a.bearing_rad - b.bearing_rad) < 2 * a.sigma_bearing_rad)
        assert np.all(np.abs(a.range_m - b.range_m) < 2 * a.sigma_range_m)
        assert np.all(a.sigma_bearing_rad > 0) and np.all(a.sigma_range_m > 0)


def test_sonar_corners_on_noise_only(frames):
    sf = frames[0].sonar
    rng = np.random.default_rng(0)
    noise = sf.replace(intensity=rng.integers(0, 40, sf.intensity.shape).astype(np.uint8))
    res = detect_sonar_corners(noise)
    assert not res.found and {"f0", "f1", "f2", "f3"} <= set(res.missing)


def test_points_csv_and_json(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("# picked by hand\nframe,sensor,id,u_px,v_px,bearing_deg,range_m,sigma_px\n"
                 "0,camera1,n11,100.5,200.25,,,0.4\n\n3,sonar,f2,,,-9.5,4.62,\n")
    pts = read_points(p, sonar_name="sonar")
    assert len(pts) == 2 and pts[0].u_px == 100.5 and pts[0].sigma_px == 0.4
    assert pts[1].is_sonar and pts[1].range_m == 4.62
    j = tmp_path / "p.json"
    j.write_text('{"points": [{"frame": 1, "sensor": "camera2", "id": "f0", "u_px": 3, '
                 '"v_px": 4}]}')
    assert read_points(j)[0].sensor == "camera2"


@pytest.mark.parametrize(("line", "match"), [
    ("0,camera1,n11,abc,2,,", "line 3: u_px must be a number"),
    ("0,camera1,x9,1,2,,", "line 3: id must look like"),
    ("0,camera1,n11,1,2,3,4", "line 3: give either"),
    ("0,camera1,n11,1,,,", "line 3: a camera point needs both"),
    ("zero,camera1,n11,1,2,,", "line 3: frame must be an integer"),
    ("0,camera1,n11,1,2", "line 3: expected 7 columns"),
    ("0,camera1,n11,nan,2,,", "line 3: u_px must be finite"),
    ("0,sonar,f1,,,1.0,-2", "line 3: range_m must be > 0"),
])
def test_points_bad_line_is_named(tmp_path, line, match):
    p = tmp_path / "p.csv"
    p.write_text("frame,sensor,id,u_px,v_px,bearing_deg,range_m\n0,camera1,n12,1,2,,\n"
                 + line + "\n")
    with pytest.raises(CalibrationError, match=match):
        read_points(p)


def test_points_bad_json_entry(tmp_path):
    p = tmp_path / "p.json"
    p.write_text('[{"frame": 0, "sensor": "camera1", "id": "n11", "u_px": 1, "v_px": 2}, 5]')
    with pytest.raises(CalibrationError, match="entry 1"):
        read_points(p)
    p.write_text('[{"frame": 0,\n "sensor": }]')
    with pytest.raises(CalibrationError, match="line 2"):
        read_points(p)


# --------------------------------------------------------------------------- turbid water
def _truth_uv(fr, cam="camera1"):
    return {c["id"]: np.asarray(c["cameras"][cam]["uv"]) for c in fr.truth["corners"]
            if c["optical"]}


def test_optical_corners_turbid_water_default_path():
    """Turbid water at 2.5 m, 960 x 540: the lower half of the phantom is markedly
    darker and hazier than the upper (lit from above), red is gone, the edges are
    blurred over ~7 px. The plain albedo fit rejected even the true outline and the
    default path found nothing; the lit and veiled colour model, the outline fitted to
    the frame's edge and the grid refinement find the corners, none wrong."""
    scene = Scene(water=WATER_PRESETS["turbid"])
    fr = simulate_pose(scene, PhantomPose(depth_m=1.2, distance_m=2.5, rotation_deg=0.0),
                       seed=4, camera_size=(960, 540), n_elevation_samples=4)
    errs, n_vis, _dets = _detect_both(fr)
    e = np.asarray(errs)
    assert e.size >= 0.9 * n_vis
    assert e.max() < 1.0
    assert np.sqrt(np.mean(e ** 2)) <= 0.35


@pytest.mark.parametrize("water", ["clear", "turbid"])
def test_optical_corners_ambiguous_orientation_reports_nothing(water):
    """A phantom whose red plates are as blue as its blue ones looks the same after half
    a turn: which corner is which cannot be told, so nothing is reported (the old
    labeller picked one of the two and named every corner, half the time wrongly)."""
    from sonoptic.sim.scene import PlateMaterial

    base = Phantom()
    blue = base.material("B").albedo_rgb
    mats = tuple(PlateMaterial(m.code, m.name, blue, m.transmittance, m.backscatter)
                 if m.code == "R" else m for m in base.materials)
    pose = (PhantomPose(depth_m=1.2, distance_m=2.5, rotation_deg=0.0) if water == "turbid"
            else PhantomPose(depth_m=2.0, distance_m=4.5, rotation_deg=15.0))
    size = (960, 540) if water == "turbid" else (640, 360)
    for ph, ambiguous in ((Phantom(materials=mats), True), (base, False)):
        fr = simulate_pose(Scene(water=WATER_PRESETS[water], phantom=ph), pose, seed=4,
                           camera_size=size, n_elevation_samples=4)
        res = detect_optical_corners(fr.images["camera1"], ph)
        if ambiguous:
            assert not res.ids and not res.found
            assert set(res.missing) | set(res.outside) == _all_ids(ph)
        else:  # the same view with the real colours is labelled
            _vis, _inner, err = _score(fr, res)
            assert len(err) >= 10 and max(err.values()) < 1.5


def test_corner_visibility_clear_turbid_and_hidden():
    """The water's visibility of corners: all in clear water, fewer in turbid water at the
    same pose, and none where the corner's neighbourhood is flattened."""
    from sonoptic.calibration.optical_lowcontrast import ROSE_K, corner_visibility

    pose = PhantomPose(depth_m=2.0, distance_m=4.5, rotation_deg=15.0)
    out = {}
    for name in ("clear", "turbid"):
        fr = simulate_pose(Scene(water=WATER_PRESETS[name]), pose, seed=3,
                           camera_size=(640, 360), n_elevation_samples=4)
        img = fr.images["camera1"]
        t = _truth_uv(fr)
        out[name] = corner_visibility(img, t)
        assert set(out[name]) == set(t)
    clear = np.array(list(out["clear"].values()))
    turbid = np.array([out["turbid"][c] for c in out["clear"]])
    assert np.mean(clear >= ROSE_K) >= 0.95
    assert np.median(turbid) < 0.5 * np.median(clear)
    assert np.mean(turbid >= ROSE_K) < np.mean(clear >= ROSE_K)
    # flatten the neighbourhood of one corner: it is no longer visible, the others are
    fr = simulate_pose(Scene(water=WATER_PRESETS["clear"]), pose, seed=3,
                       camera_size=(640, 360), n_elevation_samples=4)
    img = fr.images["camera1"].copy()
    t = _truth_uv(fr)
    plate_px = float(np.linalg.norm(t["n12"] - t["n11"]))
    rr, cc = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    disc = (cc - t["n11"][0]) ** 2 + (rr - t["n11"][1]) ** 2 < (0.7 * plate_px) ** 2
    img[disc] = np.median(img[disc], axis=0).astype(np.uint8)
    vis = corner_visibility(img, t)
    assert vis["n11"] < ROSE_K <= vis["n33"]
    with pytest.raises(CalibrationError, match="at least 4"):
        corner_visibility(img, {"n11": t["n11"]})


@pytest.mark.slow
def test_optical_corners_turbid_water_low_contrast_fallback():
    """Turbid water at 3.5 m, 1080p: plate contrast of a few grey levels, edges blurred over
    ~16 px; the edge profiles find nothing, the whole-layout photometric fit finds corners
    to a fraction of a pixel, with honest sigmas, and reports no wrong one."""
    scene = Scene(water=WATER_PRESETS["turbid"])
    fr = simulate_pose(scene, PhantomPose(depth_m=2.0, distance_m=3.5, rotation_deg=-30.0),
                       seed=0, n_elevation_samples=4)
    img = fr.images["camera1"]
    t = _truth_uv(fr)
    plain = detect_optical_corners(img)  # the default path: nothing here (measured)
    assert not plain.ids
    res = detect_optical_corners(img, low_contrast=True)
    assert res.found and len(res.ids) >= 8
    e = np.array([np.linalg.norm(res.as_dict()[c] - t[c]) for c in res.ids])
    assert e.max() < 1.0
    assert np.sqrt(np.mean(e ** 2)) <= 0.5
    assert np.all(res.sigma_px > 0) and np.all(res.sigma_px <= 1.5)
    assert set(res.missing) | set(res.outside) | set(res.ids) == _all_ids()


def test_edge_profile_fit_models_the_lighting_gradient_in_turbid_blur():
    """A lit step blurred over 15 px (turbid water): the light falling off across the
    window shifts the apparent edge of ``G * ((l0 + l1 x) H(x - x0))`` by about
    the order of ``sigma**2 l1 / l0`` -- here the constant-level step model put the edge
    1.05 px off (and the blur at 16.3 px). The lit-step model (``ramp``) finds it 0.04 px
    off (blur 15.0 px); the detector uses it from an edge blur of ``_RAMP_ABOVE`` px on."""
    import cv2

    from sonoptic.calibration import optical_corners as oc

    h, w, x0, sigma = 160, 200, 100.3, 15.0
    xx = np.arange(w, dtype=np.float64)
    light = 1.0 + 0.002 * (xx - x0)                                   # l1 / l0 = 0.002 / px
    # sub-pixel step: the pixel straddling x0 takes its covered fraction
    frac = np.clip(xx + 0.5 - x0, 0.0, 1.0)[:, None]
    albedo = (1 - frac) * np.array([0.15, 0.2, 0.5]) + frac * np.array([0.55, 0.6, 0.3])
    row = (albedo * light[:, None]).astype(np.float32)
    img = np.ascontiguousarray(np.broadcast_to(row[None], (h, w, 3)))
    img = cv2.GaussianBlur(img, (0, 0), sigma, borderType=cv2.BORDER_REFLECT) + 0.1  # veil
    img = np.clip(img + np.random.default_rng(0).normal(0, 0.002, img.shape), 0, 1)
    img = img.astype(np.float32)
    ys = np.arange(40.0, 121.0, 10.0)
    centre = np.stack([np.full(ys.size, 100.0), ys], axis=1)
    normal = np.tile([1.0, 0.0], (ys.size, 1))
    lo, hi = np.full(ys.size, -45.0), np.full(ys.size, 45.0)
    init = np.zeros((ys.size, 1))
    errs = {}
    for ramp in (False, True):
        off, se, snr, blur = oc._fit_steps(img, centre, normal, lo, hi, init, sigma_init=12.0,
                                           along=3, ramp=ramp)
        assert np.all(np.isfinite(off)) and np.all(snr > 10)
        errs[ramp] = float(np.median(100.0 + off - x0))
        if ramp:
            assert np.all(np.abs(blur - sigma) < 1.5)
    assert abs(errs[True]) < 0.08
    assert abs(errs[False]) > 0.25   # the constant-level model's bias
    assert oc._RAMP_ABOVE <= sigma
