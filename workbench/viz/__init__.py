"""Views of workbench results (pyvista). The only package that imports pyvista.

Everything here draws arrays it is given — posed vertices, joint positions,
weights — and computes none of them: posing is :func:`workbench.pose_mesh`,
joints :func:`workbench.skinning.joint_positions`.
"""

from .views import (configure, mesh_plotter, motion_player, render_frames, screenshot,
                    show_side_by_side, skeleton_polydata, weights_plotter)

__all__ = ["configure", "mesh_plotter", "motion_player", "render_frames", "screenshot",
           "show_side_by_side", "skeleton_polydata", "weights_plotter"]
