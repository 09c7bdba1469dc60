"""workbench: move a rigged character's animation onto other humanoid meshes.

The public names are listed in DESIGN.md and kept stable.
"""

from .errors import WorkbenchError
from .model import Character, Landmarks, Mesh, Motion, Skeleton, Skin, SurfacePoint
from .skinning import forward_kinematics, pose_mesh
from .io import load_mesh, save_character
from .io.bvh import read_bvh, write_bvh
from .io.collada import read_collada, write_collada
from .assets.makehuman import load_character
from .pipeline import correspond
from .transfer import TransferResult, transfer

__version__ = "0.1.0"

__all__ = [
    "WorkbenchError", "Character", "Landmarks", "Mesh", "Motion", "Skeleton", "Skin", "SurfacePoint",
    "forward_kinematics", "pose_mesh", "load_mesh", "save_character", "read_bvh", "write_bvh",
    "read_collada", "write_collada", "load_character", "correspond", "transfer", "TransferResult",
]
