"""Acquisition: live camera and sonar sources, synchronization, crash-safe recording to
ROS 2 bags, lights and tilt servos, and replay.

Entry point for consumers: :class:`Rig` (``Rig.open(path or None).start()``; see
:mod:`sonoptic.acquisition.rig` for how to get frames, device states and record).

Modules: :mod:`~.source` (the threaded source interface), :mod:`~.camera` (OpenCV
``VideoCapture``), :mod:`~.sonar` (file replay, vendor-SDK extension point),
:mod:`~.simulated` (the simulator's streams), :mod:`~.devices` (Maestro serial driver,
simulated driver, lights, tilt), :mod:`~.sync`, :mod:`~.recorder`, :mod:`~.config` (the
rig YAML) and :mod:`~.rig`. User documentation: ``docs/acquisition.md``.
"""

from sonoptic.acquisition.camera import CameraSource, parse_camera_url
from sonoptic.acquisition.config import (
    DEFAULT_RIG,
    RigConfig,
    load_rig_config,
    rig_config_from_mapping,
)
from sonoptic.acquisition.devices import (
    Device,
    DeviceState,
    Light,
    MaestroDriver,
    ServoDriver,
    SimulatedServoDriver,
    TiltServo,
)
from sonoptic.acquisition.errors import (
    AcquisitionError,
    DeviceError,
    RecorderError,
    RigConfigError,
)
from sonoptic.acquisition.recorder import (
    Recorder,
    RecorderStatus,
    RecoveryReport,
    camera_topic,
    needs_recovery,
    recording_pid,
    recover_bag,
    sonar_topic,
)
from sonoptic.acquisition.replay import BagReplay, open_recording
from sonoptic.acquisition.rig import Rig
from sonoptic.acquisition.simulated import SimCameraSource, SimSonarSource, SimulatorHub
from sonoptic.acquisition.sonar import FileSonarSource, SdkSonarSource
from sonoptic.acquisition.source import (
    SOURCE_TYPES,
    FrameQueue,
    Sample,
    Source,
    SourceHealth,
    register_source_type,
)
from sonoptic.acquisition.sync import POLICIES, SyncedSet, Synchronizer, SyncStats
from sonoptic.acquisition.synthetic import PatternCameraSource, PatternSonarSource

__all__ = [
    "DEFAULT_RIG",
    "POLICIES",
    "SOURCE_TYPES",
    "AcquisitionError",
    "BagReplay",
    "CameraSource",
    "Device",
    "DeviceError",
    "DeviceState",
    "FileSonarSource",
    "FrameQueue",
    "Light",
    "MaestroDriver",
    "PatternCameraSource",
    "PatternSonarSource",
    "Recorder",
    "RecorderError",
    "RecorderStatus",
    "RecoveryReport",
    "Rig",
    "RigConfig",
    "RigConfigError",
    "Sample",
    "SdkSonarSource",
    "ServoDriver",
    "SimCameraSource",
    "SimSonarSource",
    "SimulatedServoDriver",
    "SimulatorHub",
    "Source",
    "SourceHealth",
    "SyncStats",
    "SyncedSet",
    "Synchronizer",
    "TiltServo",
    "camera_topic",
    "load_rig_config",
    "needs_recovery",
    "open_recording",
    "parse_camera_url",
    "recording_pid",
    "recover_bag",
    "register_source_type",
    "rig_config_from_mapping",
    "sonar_topic",
]
