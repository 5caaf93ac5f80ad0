"""Taught paths: densified polylines with arclength localisation.

The robot follows a path inside a constant-width virtual corridor (paper Section III). A path
is a polyline densified to nodes at most ``node_spacing`` apart (0.2 m in the reference code).
The robot is localised by projecting its position onto the path's segments; the search is
restricted to a window of arclength around the previous estimate so that a path that passes
close to itself (a loop that returns to its start, a hairpin, a figure eight) never makes the
estimate jump between branches.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drmpc.core.geometry import wrap_scalar

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Localisation:
    """Where the robot is relative to the path.

    Attributes:
        s: arclength of the closest point on the path, in [0, length].
        point: the closest point on the path (x, y).
        distance: Euclidean distance from the robot to ``point`` (the paper's d_xy).
        lateral: signed lateral offset (positive to the left of the path direction).
        heading: path heading at ``point`` (radians).
        node: index of the path node closest to ``point`` (the S_PT anchor).
        beyond_end: along-track distance past the last node (0 when not past the end).
    """

    s: float
    point: FloatArray
    distance: float
    lateral: float
    heading: float
    node: int
    beyond_end: float


class ReferencePath:
    """A polyline path densified to nodes with arclength bookkeeping.

    Args:
        points: ``(n, 2)`` polyline vertices in metres, ``n >= 2``.
        closed: append the first vertex so the path loops back to its start.
        node_spacing: maximum distance between consecutive nodes (reference code: 0.2 m).

    Raises:
        ValueError: fewer than 2 points, non-finite coordinates, or zero total length.
    """

    def __init__(self, points: ArrayLike, closed: bool = False, node_spacing: float = 0.2):
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
            raise ValueError(f"path needs at least 2 points of (x, y), got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("path contains a non-finite coordinate")
        if node_spacing <= 0:
            raise ValueError(f"node_spacing must be positive, got {node_spacing}")
        if closed and np.linalg.norm(pts[-1] - pts[0]) > 1e-9:
            pts = np.vstack([pts, pts[:1]])
        # Repeated vertices would create zero-length segments with undefined heading.
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])
        pts = pts[keep]
        if pts.shape[0] < 2:
            raise ValueError("path has zero length (all points coincide)")
        self.closed = closed
        self.vertices = pts
        self.node_spacing = node_spacing
        nodes = [pts[:1]]
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            k = max(1, int(np.ceil(np.linalg.norm(b - a) / node_spacing - 1e-9)))
            t = np.arange(1, k + 1, dtype=np.float64)[:, None] / k
            nodes.append(a + t * (b - a))
        self.nodes: FloatArray = np.vstack(nodes)
        seg = np.diff(self.nodes, axis=0)
        self.seg_len: FloatArray = np.linalg.norm(seg, axis=1)
        self.seg_dir: FloatArray = seg / self.seg_len[:, None]
        self.seg_heading: FloatArray = np.arctan2(seg[:, 1], seg[:, 0])
        self.arclength: FloatArray = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length = float(self.arclength[-1])
        # Node headings: direction of the outgoing segment, last node keeps the last one.
        self.node_heading: FloatArray = np.concatenate([self.seg_heading, self.seg_heading[-1:]])
        self.node_cos: FloatArray = np.cos(self.node_heading)
        self.node_sin: FloatArray = np.sin(self.node_heading)
        # Contiguous per-coordinate copies for the localisation hot path.
        self._nx = np.ascontiguousarray(self.nodes[:-1, 0])
        self._ny = np.ascontiguousarray(self.nodes[:-1, 1])
        self._dx = np.ascontiguousarray(self.seg_dir[:, 0])
        self._dy = np.ascontiguousarray(self.seg_dir[:, 1])
        self._arclength_list: list[float] = self.arclength.tolist()

    @property
    def num_nodes(self) -> int:
        """Number of densified nodes."""
        return int(self.nodes.shape[0])

    @property
    def start_pose(self) -> tuple[float, float, float]:
        """Pose at the start of the path, heading along it."""
        return float(self.nodes[0, 0]), float(self.nodes[0, 1]), float(self.seg_heading[0])

    @property
    def end_point(self) -> FloatArray:
        """The last node (the goal)."""
        return self.nodes[-1]

    @property
    def end_heading(self) -> float:
        """Path heading at the goal."""
        return float(self.seg_heading[-1])

    def segment_at(self, s: float) -> int:
        """Index of the segment containing arclength ``s`` (clamped to the path)."""
        i = int(np.searchsorted(self.arclength, s, side="right")) - 1
        return min(max(i, 0), self.seg_len.shape[0] - 1)

    def pose_at(self, s: float) -> tuple[float, float, float]:
        """Position and heading at arclength ``s``, clamped to [0, length]."""
        s = min(max(s, 0.0), self.length)
        i = self.segment_at(s)
        p = self.nodes[i] + (s - self.arclength[i]) * self.seg_dir[i]
        return float(p[0]), float(p[1]), float(self.seg_heading[i])

    def poses_at(self, s: FloatArray) -> FloatArray:
        """Vectorised :meth:`pose_at`: ``(k,)`` arclengths to ``(k, 3)`` poses."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        i = np.clip(np.searchsorted(self.arclength, s, side="right") - 1, 0, len(self.seg_len) - 1)
        p = self.nodes[i] + (s - self.arclength[i])[:, None] * self.seg_dir[i]
        return np.column_stack([p, self.seg_heading[i]])

    def localise(
        self,
        xy: ArrayLike,
        hint_s: float | None = None,
        window_back: float = 1.0,
        window_ahead: float = 2.0,
    ) -> Localisation:
        """Project a position onto the path.

        Args:
            xy: robot position (x, y).
            hint_s: previous arclength estimate. With a hint only segments within
                ``[hint_s - window_back, hint_s + window_ahead]`` are searched, which keeps
                the estimate on the right branch where the path passes close to itself.
                Without one the whole path is searched (ties go to the smallest arclength).
            window_back: metres of arclength searched behind the hint.
            window_ahead: metres searched ahead of the hint (more than one step of travel).

        Returns:
            The :class:`Localisation` of ``xy``.
        """
        pxy = np.asarray(xy, dtype=np.float64)
        px, py = float(pxy[0]), float(pxy[1])
        nseg = self.seg_len.shape[0]
        if hint_s is None:
            lo, hi = 0, nseg
        else:
            # bisect on a Python list: much cheaper than numpy calls for one query.
            lo = bisect.bisect_right(self._arclength_list, hint_s - window_back) - 1
            lo = min(max(lo, 0), nseg - 1)
            hi = bisect.bisect_right(self._arclength_list, hint_s + window_ahead)
            hi = min(max(hi, lo + 1), nseg)
        ax = self._nx[lo:hi]
        ay = self._ny[lo:hi]
        dx = self._dx[lo:hi]
        dy = self._dy[lo:hi]
        t = (px - ax) * dx + (py - ay) * dy
        np.clip(t, 0.0, self.seg_len[lo:hi], out=t)
        ex = px - (ax + t * dx)
        ey = py - (ay + t * dy)
        dist2 = ex * ex + ey * ey
        k = int(dist2.argmin())
        seg = lo + k
        tk = float(t[k])
        s = float(self.arclength[seg]) + tk
        cx = float(ax[k]) + tk * float(dx[k])
        cy = float(ay[k]) + tk * float(dy[k])
        ux, uy = float(dx[k]), float(dy[k])
        lateral = ux * (py - cy) - uy * (px - cx)
        beyond = 0.0
        if seg == nseg - 1:
            end = self.nodes[-1]
            beyond = max(0.0, (px - float(end[0])) * ux + (py - float(end[1])) * uy)
        node = seg if tk <= 0.5 * float(self.seg_len[seg]) else seg + 1
        return Localisation(
            s=s,
            point=np.array([cx, cy]),
            distance=math.sqrt(float(dist2[k])),
            lateral=lateral,
            heading=float(self.seg_heading[seg]),
            node=node,
            beyond_end=beyond,
        )

    def heading_error(self, theta: float, loc: Localisation) -> float:
        """Signed heading of the robot relative to the path at ``loc`` (the paper's d_theta)."""
        return wrap_scalar(theta - loc.heading)
