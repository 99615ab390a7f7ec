"""Matplotlib drawing of a RiskNav frame (kept off the step path: only ``render()`` calls it).

``rgb_array`` draws on an off-screen Agg canvas (no pyplot, no GUI backend); ``human`` shows the
same frame in a pyplot window. Overlays are named groups of ellipses that a wrapper registers with
``env.unwrapped.set_overlay(key, ellipses, color)``; they are drawn dashed on top of the scene.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from safety_filter.geometry import Ellipse, robot_ellipse


class Renderer:
    """Draws arena, obstacles, robot with heading, goal, lidar rays, noisy points and overlays.

    Args:
        width: arena width, metres.
        height: arena height, metres.
        size: frame side in pixels (the longer side when the arena is not square).
    """

    def __init__(self, width: float, height: float, size: int):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.width, self.height = float(width), float(height)
        dpi = 100
        scale = size / max(width, height)
        self.fig = Figure(figsize=(width * scale / dpi, height * scale / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0.0, 0.0, 1.0, 1.0))
        self._window: Any = None

    def draw(
        self,
        state: NDArray[np.float64],
        robot_semi_axes: Sequence[float],
        goal: NDArray[np.float64],
        goal_tolerance: float,
        obstacles: Sequence[Ellipse],
        ray_origin: NDArray[np.float64],
        ray_ends: NDArray[np.float64],
        noisy_points: NDArray[np.float64],
        overlays: Mapping[str, tuple[list[Ellipse], Any]],
        collision: bool = False,
    ) -> NDArray[np.uint8]:
        """Draw one frame and return it as an ``(H, W, 3)`` uint8 array."""
        from matplotlib.collections import LineCollection
        from matplotlib.patches import Circle, Polygon

        ax = self.ax
        ax.clear()
        ax.set_xlim(0.0, self.width)
        ax.set_ylim(0.0, self.height)
        ax.set_aspect("equal")
        ax.set_axis_off()
        ax.add_patch(Polygon([(0, 0), (self.width, 0), (self.width, self.height),
                              (0, self.height)], closed=True, fill=True, fc="#f7f7f2",
                             ec="black", lw=2.0))
        for obs in obstacles:
            ax.add_patch(Polygon(obs.boundary(48), closed=True, fc="#8c8c8c", ec="#404040",
                                 lw=1.0, alpha=0.9))
        if len(ray_ends):
            segs = np.stack([np.broadcast_to(ray_origin, ray_ends.shape), ray_ends], axis=1)
            ax.add_collection(LineCollection(segs, colors="#f4a261", linewidths=0.5, alpha=0.6))
        if len(noisy_points):
            ax.scatter(noisy_points[:, 0], noisy_points[:, 1], s=6, c="#d62828", zorder=5)
        for _key, (ellipses, color) in overlays.items():
            for ell in ellipses:
                ax.add_patch(Polygon(ell.boundary(64), closed=True, fill=False, ec=color,
                                     lw=1.5, ls="--", zorder=6))
        ax.add_patch(Circle(tuple(goal), goal_tolerance, fc="#2a9d8f", ec="#1d6f65",
                            alpha=0.8, zorder=4))
        robot = robot_ellipse(state, robot_semi_axes)
        ax.add_patch(Polygon(robot.boundary(48), closed=True,
                             fc="#e63946" if collision else "#457b9d", ec="black", lw=1.0,
                             zorder=7))
        a = float(robot_semi_axes[0])
        tip = state[:2] + 1.5 * a * np.array([np.cos(state[2]), np.sin(state[2])])
        ax.plot([state[0], tip[0]], [state[1], tip[1]], color="black", lw=1.5, zorder=8)
        self.canvas.draw()
        frame = np.asarray(self.canvas.buffer_rgba())[:, :, :3]
        return np.ascontiguousarray(frame, dtype=np.uint8)

    def show(self, frame: NDArray[np.uint8], fps: float) -> None:
        """Display ``frame`` in a pyplot window (``render_mode="human"``)."""
        import matplotlib.pyplot as plt

        if self._window is None:
            plt.ion()
            fig, ax = plt.subplots()
            ax.set_axis_off()
            self._window = (fig, ax.imshow(frame))
        else:
            self._window[1].set_data(frame)
        self._window[0].canvas.draw_idle()
        plt.pause(1.0 / fps)

    def close(self) -> None:
        """Close the human window, if any."""
        if self._window is not None:
            import matplotlib.pyplot as plt

            plt.close(self._window[0])
            self._window = None
