"""Views of workbench results (pyvista). The only package that imports pyvista.

Everything here draws arrays it is given — posed vertices, joint positions,
weights, per-vertex errors — and computes none of them: posing is
:func:`workbench.pose_mesh`, joints :func:`workbench.skinning.joint_positions`,
errors :mod:`workbench.metrics`. :class:`LandmarkPicker` turns clicks into
landmark pairs (its logic, snapping and pairing, is :class:`PickerState`).
"""

from .picker import LandmarkPicker, PickerState
from .views import (OVERLAY_COLORS, add_markers, configure, landmarks_plotter, marker_radius, mesh_plotter,
                    motion_player, overlay_plotter, render_frames, scalar_plotter, screenshot,
                    show_overlays_side_by_side, show_scalars_side_by_side, show_side_by_side,
                    skeleton_polydata, weights_plotter)

__all__ = ["configure", "mesh_plotter", "motion_player", "render_frames", "screenshot",
           "show_side_by_side", "skeleton_polydata", "weights_plotter", "scalar_plotter",
           "show_scalars_side_by_side", "overlay_plotter", "show_overlays_side_by_side", "landmarks_plotter",
           "add_markers", "marker_radius", "OVERLAY_COLORS", "LandmarkPicker", "PickerState"]
from .views import (CATEGORY_COLORS, REFERENCE_COLOR, motion_player_side_by_side, poses_side_by_side,  # noqa: E402
                    skeleton_side_by_side, weights_browser, weights_side_by_side)

__all__ += ["skeleton_side_by_side", "weights_side_by_side", "weights_browser", "poses_side_by_side",
            "motion_player_side_by_side", "CATEGORY_COLORS", "REFERENCE_COLOR"]
from .views import EnergyMonitor, energy_monitor  # noqa: E402

__all__ += ["energy_monitor", "EnergyMonitor"]
