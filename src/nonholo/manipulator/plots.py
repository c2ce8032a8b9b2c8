"""The mobile manipulator's plots, under their former module: see :mod:`nonholo.viz.arm`."""

from nonholo.viz.arm import (
    plot_ee_error,
    plot_ee_path,
    plot_joints,
    plot_manipulability,
    plot_result,
    plot_top_view,
)

__all__ = [
    "plot_ee_error",
    "plot_ee_path",
    "plot_joints",
    "plot_manipulability",
    "plot_result",
    "plot_top_view",
]
