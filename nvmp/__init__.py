"""NVMP: a virtual 6-DOF motion platform after the NYSCEDII Virtual Motion Platform paper.

The numerical core (geometry, kinematics, limits, scaling) is plain functions over numpy arrays;
see docs/ARCHITECTURE.md. DOF order everywhere: roll, pitch, yaw (rad), heave, surge, sway (m).
"""

from nvmp.core.dofs import DOF_NAMES, DOF_UNITS
from nvmp.core.platform import ForwardKinematicsError, Platform
from nvmp.formats.platform_file import PlatformFileError, default_platform, load_platform, save_platform

__all__ = [
    "DOF_NAMES",
    "DOF_UNITS",
    "ForwardKinematicsError",
    "Platform",
    "PlatformFileError",
    "default_platform",
    "load_platform",
    "save_platform",
]
__version__ = "0.1.0"
