"""sonoptic: underwater optical-sonar image fusion.

Subpackages, one per concern:

``sonoptic.sonar``
    The sonar frame model, fan rendering and sonar enhancement.
``sonoptic.io``
    Readers and writers: ARIS, Oculus, ROS 2 bags, native NPZ, optical images/videos.
``sonoptic.optical``
    Optical (camera) image enhancement.
``sonoptic.metrics``
    Image quality measures (UIQM, UCIQE, CNR, IoU).
``sonoptic.sim``
    The tank simulator of the article's experiment.
"""

from sonoptic.errors import FrameValidationError, SonarFormatError, SonopticError
from sonoptic.sonar.frame import SonarFrame

__all__ = ["FrameValidationError", "SonarFormatError", "SonarFrame", "SonopticError", "__version__"]

__version__ = "0.1.0"
