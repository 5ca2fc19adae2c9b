"""The scene model of the tank simulator: tank, water, rig, RGB phantom and its poses.

Plain frozen dataclasses with documented defaults, loadable from YAML through
:func:`load_tank`, :func:`load_water`, :func:`load_rig`, :func:`load_phantom` and
:func:`load_poses` (strict: unknown keys, wrong units, wrong types and invalid values
raise :class:`~sonoptic.sim.config.SceneConfigError` naming the key). Units are part
of every key name (``_m`` metres, ``_deg`` degrees, ``_hz``, ``_mps``, ``_db``,
``_per_m``); ``_rgb`` triples are linear red, green, blue values.

World frame
-----------
Right-handed, metres. The origin is on the water surface at the tank wall that carries
the rig, level with the rig's reference point along the wall (the rig itself sits at
``rig.position_m``, by default 0.3 m into the tank and 0.5 m deep). **x** runs along
that wall to the right (as seen looking into the tank), **y** is horizontal,
perpendicular to the wall, pointing into the tank, **z** points up (the water surface
is ``z = 0``, the floor ``z = -tank.depth_m``). The tank interior is ``|x| <= width_m / 2``,
``0 <= y <= length_m``, ``-depth_m <= z <= 0``.

Sensor frames
-------------
Every sensor hangs on a bracket of the rig (:class:`Mount`): its *body* frame (x right,
y forward, z up) is the rig frame turned by the bracket's ``yaw_deg`` (about z, positive
turns the sensor to the left), then the servo ``tilt_deg`` (about the body x axis,
positive looks up, limited to +-45 deg) and ``roll_deg`` (about the forward axis). The
sonar frame *is* the body frame (x right, y forward, z up: bearing ``atan2(x, y)``,
elevation ``asin(z / r)``). The camera frame follows OpenCV (x right, y down, z
forward): ``x_c = x_b``, ``y_c = -z_b``, ``z_c = y_b``.

Phantom
-------
The RGB phantom (article §2.3) is a square frame of ``frame_size_m`` (1.5 m) holding a
4 x 4 mosaic of ``plate_size_m`` (35.25 cm) plates; the border of the frame around the
mosaic is the aluminium frame itself. Its local frame has **u** to the right and **v**
up as seen from the rig at rotation 0, and **n** (the face normal) pointing at the rig.
``layout`` lists the plate codes row by row, *top row first*, left to right as seen
from the front; the default is::

    R G B A
    G A A R
    B A A G
    A R G B

with R/G/B red, green and blue anodised aluminium plates and A clear acrylic. The
layout has no rotational symmetry, so the phantom's orientation is always decidable.
A pose (:class:`PhantomPose`) places the phantom centre at ``depth_m`` below the
surface and ``distance_m`` ahead of the rig (along y), ``lateral_m`` to the right, then
turns it by ``rotation_deg`` about the vertical axis through its centre (positive:
the phantom's right edge moves away from the rig, i.e. counter-clockwise seen from
above).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from sonoptic.sim.config import SceneConfigError, from_mapping, load_yaml

__all__ = [
    "ARTICLE_POSES",
    "POSE_PLANS",
    "SPREAD_POSES",
    "WATER_PRESETS",
    "Camera",
    "Light",
    "Mount",
    "Phantom",
    "PhantomPose",
    "PlateMaterial",
    "Rig",
    "Scene",
    "Sonar",
    "Surface",
    "Tank",
    "Water",
    "article_poses",
    "load_phantom",
    "load_poses",
    "load_rig",
    "load_tank",
    "load_water",
]

RGB = tuple[float, float, float]


def _check_rgb(name: str, value: RGB, *, lo: float = 0.0, hi: float | None = None) -> None:
    for v in value:
        if not math.isfinite(v) or v < lo or (hi is not None and v > hi):
            rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
            raise SceneConfigError(name, f"each value must be {rng}, got {list(value)!r}")


def _check(name: str, ok: bool, message: str) -> None:
    if not ok:
        raise SceneConfigError(name, message)


def _positive(name: str, value: float) -> None:
    _check(name, math.isfinite(value) and value > 0, f"must be > 0, got {value!r}")


def _finite(name: str, values: float | Sequence[float]) -> None:
    vals = list(values) if isinstance(values, Sequence) else [values]
    _check(name, all(isinstance(v, int | float) and math.isfinite(v) for v in vals),
           f"must be finite, got {values!r}")


def _nonneg(name: str, value: float) -> None:
    _check(name, math.isfinite(value) and value >= 0, f"must be >= 0, got {value!r}")


# --------------------------------------------------------------------------- tank
@dataclass(frozen=True)
class Surface:
    """Optical albedo and acoustic backscatter of a tank surface.

    Parameters
    ----------
    albedo_rgb : (float, float, float)
        Diffuse reflectance per channel in [0, 1] (for the water surface seen from
        below: its radiance relative to the ambient light).
    backscatter : float
        Acoustic backscatter strength at normal incidence, linear, relative to
        aluminium (1.0).
    """

    albedo_rgb: RGB = (0.35, 0.38, 0.36)
    backscatter: float = 0.3

    def __post_init__(self) -> None:
        _check_rgb("albedo_rgb", self.albedo_rgb, hi=1.0)
        _nonneg("backscatter", self.backscatter)


@dataclass(frozen=True)
class Tank:
    """The test tank (article: 20 m x 35 m, 9.6 m deep).

    Parameters
    ----------
    width_m, length_m, depth_m : float
        Size along x (the rig's wall), along y (away from that wall) and water depth.
    walls, floor, surface : Surface
        Materials of the side walls, of the floor and of the water surface.
    """

    width_m: float = 20.0
    length_m: float = 35.0
    depth_m: float = 9.6
    walls: Surface = field(default_factory=lambda: Surface((0.30, 0.34, 0.33), 0.4))
    floor: Surface = field(default_factory=lambda: Surface((0.25, 0.27, 0.24), 0.5))
    surface: Surface = field(default_factory=lambda: Surface((0.9, 0.95, 1.0), 0.05))

    def __post_init__(self) -> None:
        for name in ("width_m", "length_m", "depth_m"):
            _positive(name, getattr(self, name))


# --------------------------------------------------------------------------- water
@dataclass(frozen=True)
class Water:
    """Optical and acoustic properties of the water.

    The optical image formation (article Eq. 1 in the revised form of Akkaynak &
    Treibitz 2018) uses separate coefficients for the direct signal and the
    backscatter: ``I = J exp(-attenuation d) + veiling (1 - exp(-backscatter d))``.

    Parameters
    ----------
    attenuation_per_m_rgb : (float, float, float)
        Beam attenuation of the direct signal per channel (1/m).
    backscatter_per_m_rgb : (float, float, float)
        Backscatter coefficient per channel (1/m): how fast the veiling light builds up.
    veiling_light_rgb : (float, float, float)
        Background (veiling) light colour, linear radiance at infinite distance.
    ambient_light_rgb : (float, float, float)
        Daylight irradiance just below the surface.
    downwelling_per_m_rgb : (float, float, float)
        Diffuse attenuation of the daylight with depth (1/m).
    veiling_gradient : float
        Vertical gradient ``g`` of the veiling light: looking along a ray of elevation
        ``e`` it is ``veiling_light_rgb * exp(g * sin(e))`` (brighter towards the surface).
    forward_scatter_mrad_per_m : float
        Turbidity: standard deviation of the forward-scatter blur, in milliradians of
        view angle per metre of path (blur grows linearly with distance).
    sound_speed_mps : float
        Speed of sound (m/s).
    absorption_db_per_m : float
        Acoustic absorption (dB/m, one way) at the sonar frequency.
    volume_backscatter : float
        Acoustic volume reverberation of particles (linear, relative to aluminium, per
        metre of range).
    """

    attenuation_per_m_rgb: RGB = (0.55, 0.11, 0.19)
    backscatter_per_m_rgb: RGB = (0.30, 0.14, 0.18)
    veiling_light_rgb: RGB = (0.012, 0.30, 0.27)
    ambient_light_rgb: RGB = (1.0, 1.0, 1.0)
    downwelling_per_m_rgb: RGB = (0.45, 0.09, 0.14)
    veiling_gradient: float = 1.5
    forward_scatter_mrad_per_m: float = 0.5
    sound_speed_mps: float = 1482.0
    absorption_db_per_m: float = 1.1
    volume_backscatter: float = 0.002

    def __post_init__(self) -> None:
        for name in ("attenuation_per_m_rgb", "backscatter_per_m_rgb", "downwelling_per_m_rgb"):
            _check_rgb(name, getattr(self, name), hi=20.0)
        _check_rgb("veiling_light_rgb", self.veiling_light_rgb, hi=1.0)
        _check_rgb("ambient_light_rgb", self.ambient_light_rgb, hi=10.0)
        _nonneg("forward_scatter_mrad_per_m", self.forward_scatter_mrad_per_m)
        _check("veiling_gradient", math.isfinite(self.veiling_gradient)
               and abs(self.veiling_gradient) <= 10, f"must be within -10..10, got "
                                                     f"{self.veiling_gradient!r}")
        _check("sound_speed_mps", 1300.0 <= self.sound_speed_mps <= 1700.0,
               f"must be a speed of sound in water, 1300..1700 m/s, got {self.sound_speed_mps!r}")
        _nonneg("absorption_db_per_m", self.absorption_db_per_m)
        _nonneg("volume_backscatter", self.volume_backscatter)


#: Named water presets accepted wherever a water file is (``--water turbid``).
WATER_PRESETS: dict[str, Water] = {
    "tank": Water(),
    "clear": Water(attenuation_per_m_rgb=(0.36, 0.07, 0.06),
                   backscatter_per_m_rgb=(0.04, 0.03, 0.03),
                   veiling_light_rgb=(0.03, 0.22, 0.30), downwelling_per_m_rgb=(0.38, 0.06, 0.05),
                   forward_scatter_mrad_per_m=0.05, volume_backscatter=0.0005),
    "turbid": Water(attenuation_per_m_rgb=(0.95, 0.48, 0.60),
                    backscatter_per_m_rgb=(0.70, 0.50, 0.55),
                    veiling_light_rgb=(0.08, 0.36, 0.28), downwelling_per_m_rgb=(0.8, 0.35, 0.45),
                    forward_scatter_mrad_per_m=3.0, volume_backscatter=0.01),
}


# --------------------------------------------------------------------------- rig
@dataclass(frozen=True)
class Mount:
    """Pose of a sensor or light on the rig.

    Parameters
    ----------
    position_m : (float, float, float)
        Position in the rig frame (x right, y forward, z up).
    yaw_deg : float
        Fixed bracket yaw about z (positive turns left).
    tilt_deg : float
        Servo tilt about the bracket's x axis, positive looks up; within +-45 deg.
    roll_deg : float
        Fixed roll about the forward axis (positive: right side down).
    """

    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    tilt_deg: float = -17.0
    roll_deg: float = 0.0

    def __post_init__(self) -> None:
        _finite("position_m", self.position_m)
        _check("tilt_deg", -45.0 <= self.tilt_deg <= 45.0,
               f"servo tilt must be within -45..45 deg, got {self.tilt_deg!r}")
        _check("yaw_deg", -180.0 <= self.yaw_deg <= 180.0, f"must be within -180..180 deg, "
                                                           f"got {self.yaw_deg!r}")
        _check("roll_deg", -180.0 <= self.roll_deg <= 180.0, f"must be within -180..180 deg, "
                                                             f"got {self.roll_deg!r}")

    def with_tilt(self, tilt_deg: float) -> Mount:
        """Copy with another servo tilt (validated)."""
        return Mount(self.position_m, self.yaw_deg, tilt_deg, self.roll_deg)


@dataclass(frozen=True)
class Camera:
    """An underwater camera: OpenCV pinhole + distortion model, sensor and mount.

    Parameters
    ----------
    name : str
        Identifier (``camera1``); used for file names and ROS topics.
    width, height : int
        Image size in pixels (default 1920 x 1080).
    fx, fy, cx, cy : float
        Intrinsics in pixels *for the full resolution*, calibrated in water.
    distortion : (k1, k2, p1, p2, k3)
        OpenCV (``cv2.projectPoints``) distortion coefficients.
    mount : Mount
        Bracket pose and servo tilt.
    exposure : float
        Linear gain from scene radiance to sensor value.
    read_noise : float
        Standard deviation of the additive sensor noise (linear, fraction of full scale).
    shot_noise : float
        Signal-dependent noise: variance ``shot_noise * signal``.
    gamma : float
        Encoding gamma of the output (``out = linear ** (1 / gamma)``).
    vignetting : float
        Exponent of the natural vignetting ``cos(field angle) ** vignetting`` (4 is the
        ideal thin lens; 0 switches it off).
    """

    name: str = "camera1"
    width: int = 1920
    height: int = 1080
    fx: float = 1450.0
    fy: float = 1450.0
    cx: float = 959.5
    cy: float = 539.5
    distortion: tuple[float, float, float, float, float] = (0.10, -0.05, 0.0004, -0.0003, 0.0)
    mount: Mount = field(default_factory=lambda: Mount((-0.30, 0.05, 0.12)))
    exposure: float = 1.0
    read_noise: float = 0.004
    shot_noise: float = 0.002
    gamma: float = 2.2
    vignetting: float = 4.0

    def __post_init__(self) -> None:
        _nonneg("vignetting", self.vignetting)
        _check("width", self.width > 0, f"must be > 0, got {self.width!r}")
        _check("height", self.height > 0, f"must be > 0, got {self.height!r}")
        for name in ("fx", "fy", "exposure", "gamma"):
            _positive(name, getattr(self, name))
        _finite("cx", self.cx)
        _finite("cy", self.cy)
        _finite("distortion", self.distortion)
        _nonneg("read_noise", self.read_noise)
        _nonneg("shot_noise", self.shot_noise)

    def scaled(self, width: int, height: int) -> Camera:
        """The same camera at another resolution (intrinsics scaled, pixel centres kept)."""
        sx, sy = width / self.width, height / self.height
        return Camera(self.name, width, height, self.fx * sx, self.fy * sy,
                      (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, self.distortion,
                      self.mount, self.exposure, self.read_noise, self.shot_noise, self.gamma,
                      self.vignetting)


@dataclass(frozen=True)
class Sonar:
    """A BlueView-M900-2250-like multibeam imaging sonar.

    Parameters
    ----------
    name : str
        Identifier.
    n_beams : int
        Number of beams (768).
    fov_deg : float
        Horizontal field of view between the outermost beam centres (130 deg).
    beam_spacing : {"sine", "uniform"}
        ``"sine"`` (default): beam centres equally spaced in ``sin(bearing)``, as a
        uniform linear array steers them: 0.135 deg apart at broadside, 0.32 deg at
        +-65 deg (0.17 deg mean; the vendor's nominal figure is 0.18 deg).
        ``"uniform"``: equal angles.
    beam_width_deg : float
        -3 dB horizontal beam width at broadside (1 deg at 2250 kHz); a steered beam
        widens as ``1 / cos(bearing)``.
    sidelobe_db : float
        Level of the beam pattern's side lobes (leakage into neighbour beams).
    vertical_aperture_deg : float
        Full vertical aperture (20 deg). Nothing outside ``+-aperture/2`` echoes; inside
        the vertical pattern falls to -3 dB at the edges.
    range_min_m, range_max_m : float
        Centres of the first and last range bin.
    n_ranges : int
        Number of range bins (evenly spaced).
    frequency_hz : float
        Acoustic frequency.
    n_elevation_samples : int
        Elevation rays per beam used to integrate over the vertical aperture (200: a
        0.1 deg step, about 1 cm across a plate at 6 m). At 24 the footprint of a plate
        is striped along range and clean renders put plate heights 1-6 cm low; 200
        removes that (+0.01 cm) at the same render time (beamforming dominates).
    tvg_exponent : float
        Time-varied gain ``r ** tvg_exponent`` (plus absorption compensation); 2 exactly
        compensates the area-scattering spreading loss ``r ** -2`` of the model.
    gain_db : float
        Receiver gain.
    noise_level : float
        RMS amplitude of the complex receiver noise at the input of the time-varied gain
        (linear amplitude units, where an aluminium plate at normal incidence gives
        about 1 after the gain). The noise passes through the TVG, so in the frame it
        grows with range as ``sqrt(r ** tvg_exponent * 10 ** (2 alpha r / 10))``: 0.036
        gives about 0.34 at 5 m in the default water, an article-like raw CNR (~0.3).
    range_resolution_bins : float
        Pulse-length smoothing along range (standard deviation in bins).
    mount : Mount
        Bracket pose and servo tilt.
    """

    name: str = "sonar"
    n_beams: int = 768
    fov_deg: float = 130.0
    beam_spacing: Literal["sine", "uniform"] = "sine"
    beam_width_deg: float = 1.0
    sidelobe_db: float = -25.0
    vertical_aperture_deg: float = 20.0
    range_min_m: float = 0.5
    range_max_m: float = 10.0
    n_ranges: int = 1500
    frequency_hz: float = 2.25e6
    n_elevation_samples: int = 200
    tvg_exponent: float = 2.0
    gain_db: float = 0.0
    noise_level: float = 0.036
    range_resolution_bins: float = 1.0
    mount: Mount = field(default_factory=lambda: Mount((0.0, 0.0, 0.0)))

    def __post_init__(self) -> None:
        _check("n_beams", self.n_beams >= 2, f"must be >= 2, got {self.n_beams!r}")
        _check("fov_deg", 0 < self.fov_deg < 180, f"must be in (0, 180), got {self.fov_deg!r}")
        _check("beam_spacing", self.beam_spacing in ("sine", "uniform"),
               f"must be 'sine' or 'uniform', got {self.beam_spacing!r}")
        _positive("beam_width_deg", self.beam_width_deg)
        _check("sidelobe_db", self.sidelobe_db <= 0, f"must be <= 0 dB, got {self.sidelobe_db!r}")
        _check("vertical_aperture_deg", 0 < self.vertical_aperture_deg < 90,
               f"must be in (0, 90), got {self.vertical_aperture_deg!r}")
        _positive("range_min_m", self.range_min_m)
        _check("range_max_m", self.range_max_m > self.range_min_m,
               f"must be > range_min_m ({self.range_min_m!r}), got {self.range_max_m!r}")
        _check("n_ranges", self.n_ranges >= 2, f"must be >= 2, got {self.n_ranges!r}")
        _positive("frequency_hz", self.frequency_hz)
        _check("n_elevation_samples", self.n_elevation_samples >= 2,
               f"must be >= 2, got {self.n_elevation_samples!r}")
        _nonneg("noise_level", self.noise_level)
        _nonneg("range_resolution_bins", self.range_resolution_bins)
        _check("tvg_exponent", math.isfinite(self.tvg_exponent) and 0 <= self.tvg_exponent <= 4,
               f"must be within 0..4 (2 compensates the spreading), got {self.tvg_exponent!r}")
        _check("gain_db", math.isfinite(self.gain_db) and abs(self.gain_db) <= 60,
               f"must be within -60..60 dB, got {self.gain_db!r}")


@dataclass(frozen=True)
class Light:
    """A dimmable LED light (DeepSea SeaLite-like).

    Parameters
    ----------
    name : str
        Identifier.
    mount : Mount
        Pose on the rig (the light shines along its body y axis).
    cone_half_angle_deg : float
        Half angle where the beam has fallen to half intensity.
    intensity : float
        Dimmer setting in [0, 1].
    on : bool
        Switched on.
    power : float
        Radiant intensity at full setting (linear units: irradiance at 1 m on axis,
        relative to the daylight at the surface).
    """

    name: str = "light1"
    mount: Mount = field(default_factory=lambda: Mount((-0.55, 0.05, 0.15)))
    cone_half_angle_deg: float = 35.0
    intensity: float = 0.7
    on: bool = True
    power: float = 40.0

    def __post_init__(self) -> None:
        _check("cone_half_angle_deg", 0 < self.cone_half_angle_deg < 90,
               f"must be in (0, 90), got {self.cone_half_angle_deg!r}")
        _check("intensity", 0.0 <= self.intensity <= 1.0,
               f"must be within 0..1, got {self.intensity!r}")
        _nonneg("power", self.power)


def _default_cameras() -> tuple[Camera, ...]:
    return (
        Camera(),
        Camera(name="camera2", fx=1446.0, fy=1449.0, cx=962.0, cy=537.0,
               distortion=(0.095, -0.045, -0.0003, 0.0002, 0.0),
               mount=Mount((0.30, 0.05, 0.12))),
    )


def _default_lights() -> tuple[Light, ...]:
    return (Light(), Light(name="light2", mount=Mount((0.55, 0.05, 0.15))))


@dataclass(frozen=True)
class Rig:
    """The optical-sonar rig: two cameras, one sonar, two lights on a wall mount.

    Parameters
    ----------
    position_m : (float, float, float)
        Rig reference point in the world frame (default 0.3 m off the wall, 0.5 m below
        the surface).
    yaw_deg : float
        Heading of the rig about z (0: looking along +y).
    cameras : tuple of Camera
        The cameras (two by default; names must be unique).
    sonar : Sonar
        The sonar.
    lights : tuple of Light
        The lights.
    """

    position_m: tuple[float, float, float] = (0.0, 0.3, -0.5)
    yaw_deg: float = 0.0
    cameras: tuple[Camera, ...] = field(default_factory=_default_cameras)
    sonar: Sonar = field(default_factory=Sonar)
    lights: tuple[Light, ...] = field(default_factory=_default_lights)

    def __post_init__(self) -> None:
        names = [c.name for c in self.cameras] + [self.sonar.name]
        dup = {n for n in names if names.count(n) > 1}
        _check("cameras", not dup, f"sensor names must be unique, repeated: {sorted(dup)}")
        _check("cameras", len(self.cameras) >= 1, "at least one camera is needed")
        lights = [li.name for li in self.lights]
        dup_l = {n for n in lights if lights.count(n) > 1}
        _check("lights", not dup_l, f"light names must be unique, repeated: {sorted(dup_l)}")
        _finite("position_m", self.position_m)
        _check("yaw_deg", math.isfinite(self.yaw_deg) and -180.0 <= self.yaw_deg <= 180.0,
               f"must be within -180..180 deg, got {self.yaw_deg!r}")

    def with_tilt(self, sensor: str, tilt_deg: float) -> Rig:
        """Copy with sensor ``sensor`` (a camera or the sonar name, or ``"all"``) re-tilted."""
        import dataclasses

        cams = tuple(dataclasses.replace(c, mount=c.mount.with_tilt(tilt_deg))
                     if sensor in (c.name, "all") else c for c in self.cameras)
        son = self.sonar
        if sensor in (son.name, "all"):
            son = dataclasses.replace(son, mount=son.mount.with_tilt(tilt_deg))
        if sensor not in [c.name for c in self.cameras] + [son.name, "all"]:
            raise SceneConfigError("sensor", f"no sensor named {sensor!r}")
        return dataclasses.replace(self, cameras=cams, sonar=son)

    def with_lights(self, *, on: bool | None = None, intensity: float | None = None) -> Rig:
        """Copy with every light switched and/or dimmed."""
        import dataclasses

        lights = tuple(dataclasses.replace(
            li, on=li.on if on is None else on,
            intensity=li.intensity if intensity is None else intensity) for li in self.lights)
        return dataclasses.replace(self, lights=lights)

    def camera(self, name: str) -> Camera:
        """The camera called ``name``."""
        for c in self.cameras:
            if c.name == name:
                return c
        raise SceneConfigError("cameras", f"no camera named {name!r}; have "
                                          f"{[c.name for c in self.cameras]}")


# --------------------------------------------------------------------------- phantom
@dataclass(frozen=True)
class PlateMaterial:
    """A plate kind of the phantom.

    Parameters
    ----------
    code : str
        One-letter code used in :attr:`Phantom.layout`.
    name : str
        Description.
    albedo_rgb : (float, float, float)
        Diffuse optical reflectance.
    transmittance : float
        Optical transmittance (clear acrylic ~0.9: the water behind shows through).
    backscatter : float
        Acoustic backscatter at normal incidence relative to aluminium (1.0).
    incidence_exponent : float
        Backscatter falls as ``cos(incidence) ** incidence_exponent``.
    """

    code: str = "R"
    name: str = "red aluminium"
    albedo_rgb: RGB = (0.75, 0.08, 0.06)
    transmittance: float = 0.0
    backscatter: float = 1.0
    incidence_exponent: float = 2.0

    def __post_init__(self) -> None:
        _check("code", len(self.code) == 1, f"must be one character, got {self.code!r}")
        _check_rgb("albedo_rgb", self.albedo_rgb, hi=1.0)
        _check("transmittance", 0.0 <= self.transmittance <= 1.0,
               f"must be within 0..1, got {self.transmittance!r}")
        _nonneg("backscatter", self.backscatter)
        _nonneg("incidence_exponent", self.incidence_exponent)


def _default_materials() -> tuple[PlateMaterial, ...]:
    return (
        PlateMaterial("R", "red aluminium", (0.75, 0.08, 0.06), 0.0, 1.0),
        PlateMaterial("G", "green aluminium", (0.07, 0.60, 0.12), 0.0, 1.0),
        PlateMaterial("B", "blue aluminium", (0.05, 0.12, 0.70), 0.0, 1.0),
        PlateMaterial("A", "clear acrylic", (0.04, 0.04, 0.04), 0.9, 0.12),
    )


@dataclass(frozen=True)
class Phantom:
    """The RGB calibration phantom (see the module notes for its frame and layout).

    Parameters
    ----------
    frame_size_m : float
        Outer size of the square frame (1.5 m).
    plate_size_m : float
        Side of one square plate (0.3525 m).
    layout : tuple of str
        Plate codes, one string per row, top row first, left to right from the front.
    materials : tuple of PlateMaterial
        The plate kinds referenced by ``layout``.
    frame_albedo_rgb : (float, float, float)
        Optical reflectance of the frame (bare aluminium).
    frame_backscatter : float
        Acoustic backscatter of the frame.
    """

    frame_size_m: float = 1.5
    plate_size_m: float = 0.3525
    layout: tuple[str, ...] = ("RGBA", "GAAR", "BAAG", "ARGB")
    materials: tuple[PlateMaterial, ...] = field(default_factory=_default_materials)
    frame_albedo_rgb: RGB = (0.55, 0.56, 0.58)
    frame_backscatter: float = 0.8

    def __post_init__(self) -> None:
        _positive("frame_size_m", self.frame_size_m)
        _positive("plate_size_m", self.plate_size_m)
        _check("layout", len(self.layout) >= 1 and len({len(r) for r in self.layout}) == 1,
               f"rows must all have the same length, got {list(self.layout)!r}")
        n_rows, n_cols = len(self.layout), len(self.layout[0])
        _check("layout", n_cols >= 1, f"rows must not be empty, got {list(self.layout)!r}")
        _check("plate_size_m", max(n_rows, n_cols) * self.plate_size_m <= self.frame_size_m + 1e-9,
               f"{max(n_rows, n_cols)} plates of {self.plate_size_m} m do not fit in the "
               f"{self.frame_size_m} m frame")
        codes = [m.code for m in self.materials]
        dup_c = {c for c in codes if codes.count(c) > 1}
        _check("materials", not dup_c, f"material codes must be unique, repeated: "
                                       f"{sorted(dup_c)}")
        for r, row in enumerate(self.layout):
            for ch in row:
                _check(f"layout[{r}]", ch in codes,
                       f"unknown plate code {ch!r}; materials define {codes}")
        _check_rgb("frame_albedo_rgb", self.frame_albedo_rgb, hi=1.0)
        _nonneg("frame_backscatter", self.frame_backscatter)

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, columns)`` of the plate mosaic."""
        return len(self.layout), len(self.layout[0])

    def material(self, code: str) -> PlateMaterial:
        """The material with one-letter ``code``."""
        for m in self.materials:
            if m.code == code:
                return m
        raise SceneConfigError("materials", f"no material with code {code!r}")


@dataclass(frozen=True)
class PhantomPose:
    """One placement of the phantom (see the module notes).

    Parameters
    ----------
    depth_m : float
        Depth of the phantom centre below the surface.
    distance_m : float
        Horizontal distance from the rig reference point to the phantom centre, along y.
    rotation_deg : float
        Rotation about the vertical axis (positive: right edge away from the rig).
    lateral_m : float
        Offset of the centre to the right (x).
    tilt_deg : float
        Tilt about the phantom's u axis (positive: top edge away from the rig).
    name : str
        Label (the article poses are ``d4.5_z2.0_r+15`` style).
    """

    depth_m: float = 2.2
    distance_m: float = 5.0
    rotation_deg: float = 0.0
    lateral_m: float = 0.0
    tilt_deg: float = 0.0
    name: str = ""

    def __post_init__(self) -> None:
        _positive("depth_m", self.depth_m)
        _positive("distance_m", self.distance_m)
        _finite("lateral_m", self.lateral_m)
        _check("rotation_deg", -180.0 <= self.rotation_deg <= 180.0,
               f"must be within -180..180 deg, got {self.rotation_deg!r}")
        _check("tilt_deg", -90.0 < self.tilt_deg < 90.0,
               f"must be within -90..90 deg, got {self.tilt_deg!r}")
        if not self.name:
            object.__setattr__(self, "name", f"d{self.distance_m:g}_z{self.depth_m:g}_"
                                             f"r{self.rotation_deg:+g}")


#: The article's 28 poses (Table 3): depth 2 m at 4.5 m; depth 2.2 m at 5, 5.5, 6 m;
#: rotations 0, -15, -30, -45, 15, 30, 45 deg at each (Table 3's order).
ARTICLE_POSES: tuple[PhantomPose, ...] = tuple(
    PhantomPose(depth_m=z, distance_m=d, rotation_deg=a)
    for z, d in ((2.0, 4.5), (2.2, 5.0), (2.2, 5.5), (2.2, 6.0))
    for a in (0.0, -15.0, -30.0, -45.0, 15.0, 30.0, 45.0)
)


def article_poses() -> list[PhantomPose]:
    """The article's 28 phantom poses (a new list of :data:`ARTICLE_POSES`)."""
    return list(ARTICLE_POSES)


#: Per distance (the article's base depth): the rotations in Table 3's order, each with
#: its lateral offset (m) and depth offset (m) -- see :data:`SPREAD_POSES`.
_SPREAD_PLAN: tuple[tuple[float, float, tuple[tuple[float, float, float], ...]], ...] = (
    (4.5, 2.0, ((0.0, -1.0, -0.4), (-15.0, 0.0, -0.4), (-30.0, 1.0, -0.4),
                (-45.0, 1.0, 0.0), (15.0, 0.0, 0.0), (30.0, -1.0, 0.0), (45.0, -1.0, 0.4))),
    (5.0, 2.2, ((0.0, 1.0, 0.4), (-15.0, -1.0, 0.4), (-30.0, 1.0, -0.4),
                (-45.0, 0.0, -0.4), (15.0, 1.0, -0.4), (30.0, -1.0, 0.0), (45.0, 0.0, 0.0))),
    (5.5, 2.2, ((0.0, -1.0, 0.0), (-15.0, 0.0, 0.4), (-30.0, 1.0, 0.4),
                (-45.0, 1.0, 0.4), (15.0, -1.0, -0.4), (30.0, 0.0, -0.4), (45.0, -1.0, -0.4))),
    (6.0, 2.2, ((0.0, 1.0, 0.0), (-15.0, -1.0, 0.0), (-30.0, 1.0, 0.0),
                (-45.0, 0.0, 0.4), (15.0, 1.0, 0.4), (30.0, -1.0, 0.4), (45.0, 0.0, -0.4))),
)

#: The article's 28 distances and rotations with the phantom spread across the sonar's
#: fan (lateral offsets -1, 0, +1 m) and in height (depth offsets -0.4, 0, +0.4 m around
#: the article's 2.0 / 2.2 m), the plan to follow in the water (``--poses spread``).
#:
#: Why: the article's poses all stand straight ahead at nearly one depth, so only the
#: 4.5-6 m range spread tells the sonar's yaw from its x translation (a yaw moves every
#: footprint sideways by range x yaw, as tx does) and little tells tz from the held
#: pitch. The camera-informed footprint refinement's own bound (its speckle-correlated
#: sandwich at the true plate poses, ``benchmarks/bound_footprint.py``) is yaw 0.065 deg,
#: tx 0.53, tz 0.87 cm at the article's poses, so P(|t| > 1.5 cm) ~ 0.12 per 28-pose
#: set; on this plan yaw 0.040 deg, tx 0.29, tz 0.49-0.51 cm and P 0.003-0.005 (22
#: datasets), and 10 automatic calibrations gave all 20 translation errors <= 1.12 cm
#: (docs/calibration.md, "Planning the poses").
#:
#: The lateral offset of a plate turned by 30-45 deg is on the side the plate faces
#: (a negative rotation, right edge toward the rig, goes right; a positive one left), so
#: the sonar's incidence on the plate stays within about 45 deg: a 45 deg plate turned
#: away from the sonar's line of sight by another 10 deg of bearing was found in few
#: pings. Every pose keeps the phantom whole in both cameras and inside the sonar's fan
#: (:func:`sonoptic.sim.dataset.pose_coverage`).
SPREAD_POSES: tuple[PhantomPose, ...] = tuple(
    PhantomPose(depth_m=round(z + dz, 3), distance_m=d, rotation_deg=a, lateral_m=x,
                name=f"d{d:g}_z{round(z + dz, 3):g}_r{a:+g}_x{x:+g}")
    for d, z, rows in _SPREAD_PLAN
    for a, x, dz in rows
)

#: Named pose plans for :func:`load_poses` (``--poses NAME``).
POSE_PLANS: dict[str, tuple[PhantomPose, ...]] = {"article": ARTICLE_POSES,
                                                  "spread": SPREAD_POSES}


# --------------------------------------------------------------------------- scene
@dataclass(frozen=True)
class Scene:
    """Everything the renderers need: tank, water, rig and phantom."""

    tank: Tank = field(default_factory=Tank)
    water: Water = field(default_factory=Water)
    rig: Rig = field(default_factory=Rig)
    phantom: Phantom = field(default_factory=Phantom)

    def __post_init__(self) -> None:
        x, y, z = self.rig.position_m
        hw = self.tank.width_m / 2
        _check("rig.position_m", abs(x) <= hw and 0.0 <= y <= self.tank.length_m
               and -self.tank.depth_m <= z < 0.0,
               f"the rig must be under water inside the tank (|x| <= {hw:g}, "
               f"0 <= y <= {self.tank.length_m:g}, -{self.tank.depth_m:g} <= z < 0 m), "
               f"got {list(self.rig.position_m)!r}")


# --------------------------------------------------------------------------- loading
def _load(cls: type[Any], source: str | Path | Mapping[str, Any], key: str) -> Any:
    if isinstance(source, Mapping):
        return from_mapping(cls, source, path=key)
    data = load_yaml(source)
    if data is None:
        data = {}
    try:
        return from_mapping(cls, data, path=key)
    except SceneConfigError as exc:
        raise SceneConfigError(exc.key, exc.reason, source=str(source)) from None


def load_tank(source: str | Path | Mapping[str, Any]) -> Tank:
    """Tank from a YAML file or mapping (strict; see :mod:`sonoptic.sim.config`)."""
    return _load(Tank, source, "tank")  # type: ignore[no-any-return]


def load_water(source: str | Path | Mapping[str, Any]) -> Water:
    """Water from a YAML file, a mapping or a preset name (``tank``, ``clear``, ``turbid``)."""
    if isinstance(source, str) and source in WATER_PRESETS:
        return WATER_PRESETS[source]
    return _load(Water, source, "water")  # type: ignore[no-any-return]


def load_rig(source: str | Path | Mapping[str, Any]) -> Rig:
    """Rig from a YAML file or mapping (strict)."""
    return _load(Rig, source, "rig")  # type: ignore[no-any-return]


def load_phantom(source: str | Path | Mapping[str, Any]) -> Phantom:
    """Phantom from a YAML file or mapping (strict)."""
    return _load(Phantom, source, "phantom")  # type: ignore[no-any-return]


def load_poses(source: str | Path | Sequence[Mapping[str, Any]]) -> list[PhantomPose]:
    """Poses: a plan name (``"article"`` for the article's 28, ``"spread"`` for
    :data:`SPREAD_POSES`; see :data:`POSE_PLANS`), or a YAML/JSON file holding a list of
    pose mappings (or a mapping with a ``poses`` list)."""
    if isinstance(source, str) and source in POSE_PLANS:
        return list(POSE_PLANS[source])
    src = None
    if isinstance(source, str | Path):
        src = str(source)
        data: Any = load_yaml(source)
    else:
        data = list(source)
    if isinstance(data, Mapping):
        extra = [k for k in data if k != "poses"]
        if extra:
            raise SceneConfigError("", f"unknown key {extra[0]!r}; a poses file holds a list or "
                                       "a mapping with the single key 'poses'", source=src)
        data = data.get("poses")
    if not isinstance(data, list) or not data:
        raise SceneConfigError("poses", f"expected a non-empty list of poses, got {data!r}",
                               source=src)
    try:
        return [from_mapping(PhantomPose, p, path=f"poses[{i}]") for i, p in enumerate(data)]
    except SceneConfigError as exc:
        raise SceneConfigError(exc.key, exc.reason, source=src) from None
