"""workbench: move a rigged character's animation onto other humanoid meshes.

The public names are listed in DESIGN.md and kept stable.
"""

from .errors import WorkbenchError
from .model import Character, Landmarks, Mesh, Motion, Skeleton, Skin, SurfacePoint
from .skinning import forward_kinematics, pose_mesh

__version__ = "0.1.0"

__all__ = [
    "WorkbenchError", "Character", "Landmarks", "Mesh", "Motion", "Skeleton", "Skin", "SurfacePoint",
    "forward_kinematics", "pose_mesh",
]
