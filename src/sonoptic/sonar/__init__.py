"""Sonar frames: the data model, fan (Cartesian) rendering and enhancement."""

from sonoptic.sonar.enhance import enhance_sonar
from sonoptic.sonar.fan import COLORMAPS, FanGeometry, colorize, draw_overlay, fan_geometry, render
from sonoptic.sonar.frame import SonarFrame

__all__ = [
    "COLORMAPS",
    "FanGeometry",
    "SonarFrame",
    "colorize",
    "draw_overlay",
    "enhance_sonar",
    "fan_geometry",
    "render",
]
