"""Animation channels and procedural drivers for the scene graph.

* :class:`Channel`: keyframes on one node property (``translate``, ``orient``, ``scale``
  or one component such as ``translate.y``) with ``step``, ``linear``, ``smoothstep``
  (3u^2 - 2u^3 easing) or ``slerp`` (quaternions) interpolation, clamped outside the keys.
* :class:`CurvePath`: a Catmull-Rom curve through control points with an arc-length table,
  so motion along it has a prescribed speed.
* :class:`CarRig`: a car (chassis + wheels instancing one wheel symbol) driven along a
  path; the rolling constraint sets each wheel's spin angle to the distance its own hub
  has travelled divided by the wheel radius, and steers each wheel along its hub's
  velocity, so every contact point is instantaneously at rest (rolling without slipping).
* :class:`LookAt`: points a node's -z axis (cameras, spot lights) at a point or a node.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scenegraph import SceneGraph, quat_from_axis_angle, quat_from_matrix, quat_mul

_PROPS = {"translate": (0, 3), "orient": (1, 4), "scale": (2, 3)}
INTERPOLATIONS = ("step", "linear", "smoothstep", "slerp")


def slerp(q0, q1, u: float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (shortest arc)."""
    q0 = np.asarray(q0, np.float64)
    q1 = np.asarray(q1, np.float64)
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:  # nearly parallel: normalized lerp avoids dividing by sin(0)
        q = q0 + u * (q1 - q0)
        return q / np.linalg.norm(q)
    th = np.arccos(d)
    return (np.sin((1 - u) * th) * q0 + np.sin(u * th) * q1) / np.sin(th)


class Channel:
    """Keyframes of one node property.

    Args:
        node: Node index.
        prop: ``translate``, ``orient``, ``scale`` or a component ``translate.x`` /
            ``scale.z`` ...
        times: Key times [s], strictly increasing.
        values: One value per key (3-vectors, quaternions (x, y, z, w), or scalars).
        interp: One of :data:`INTERPOLATIONS`; ``slerp`` only for ``orient``.

    Examples:
        >>> ch = Channel(0, "translate.y", [0.0, 1.0], [0.0, 2.0], interp="smoothstep")
        >>> float(ch.evaluate(0.5))
        1.0
    """

    def __init__(self, node: int, prop: str, times, values, *, interp: str = "linear") -> None:
        base, _, comp = prop.partition(".")
        if base not in _PROPS:
            raise ValueError(f"channel property '{prop}': expected one of translate, orient, "
                             f"scale (optionally .x/.y/.z)")
        if interp not in INTERPOLATIONS:
            raise ValueError(f"interpolation '{interp}': expected one of {INTERPOLATIONS}")
        if comp and (base == "orient" or comp not in "xyz" or len(comp) != 1):
            raise ValueError(f"channel property '{prop}': components are x, y, z of "
                             f"translate or scale")
        if interp == "slerp" and base != "orient":
            raise ValueError("slerp interpolates orientations (prop = 'orient')")
        self.node, self.prop, self.base = int(node), prop, base
        self.comp = "xyz".index(comp) if comp else None
        self.times = np.asarray(times, np.float64)
        width = 1 if comp else _PROPS[base][1]
        self.values = np.asarray(values, np.float64).reshape(len(self.times), width)
        if self.times.ndim != 1 or len(self.times) == 0:
            raise ValueError("a channel needs at least one key")
        if np.any(np.diff(self.times) <= 0):
            raise ValueError("key times must be strictly increasing")
        if base == "orient":
            norms = np.linalg.norm(self.values, axis=1, keepdims=True)
            if np.any(norms == 0):
                raise ValueError("orientation keys must be nonzero quaternions")
            self.values = self.values / norms
        self.interp = interp

    def evaluate(self, t: float) -> np.ndarray:
        ts, vs = self.times, self.values
        if t <= ts[0] or len(ts) == 1:
            v = vs[0]
        elif t >= ts[-1]:
            v = vs[-1]
        else:
            k = int(np.searchsorted(ts, t, side="right")) - 1
            u = (t - ts[k]) / (ts[k + 1] - ts[k])
            if self.interp == "step":
                v = vs[k]
            elif self.interp == "slerp":
                v = slerp(vs[k], vs[k + 1], u)
            else:
                if self.interp == "smoothstep":
                    u = u * u * (3.0 - 2.0 * u)
                v = (1.0 - u) * vs[k] + u * vs[k + 1]
                if self.base == "orient":
                    v = v / np.linalg.norm(v)
        return v if self.comp is None else v[0]

    def apply(self, graph: SceneGraph, t: float) -> None:
        arr = {"translate": graph.translate, "orient": graph.orient,
               "scale": graph.scale}[self.base]
        v = self.evaluate(t)
        if self.comp is None:
            arr[self.node] = v
        else:
            arr[self.node, self.comp] = v


class CurvePath:
    """A closed or open Catmull-Rom curve through control points [m], parametrized by
    arc length through a dense table (``samples`` points).

    Examples:
        >>> import numpy as np
        >>> a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        >>> pts = np.stack([np.cos(a), 0 * a, np.sin(a)], 1)
        >>> p = CurvePath(pts, closed=True)
        >>> bool(abs(p.length - 2 * np.pi) < 0.01)
        True
    """

    def __init__(self, points, *, closed: bool = True, samples: int = 8192) -> None:
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        if len(pts) < (3 if closed else 2):
            raise ValueError("a path needs at least 3 points (closed) or 2 (open)")
        self.closed = closed
        self.control = pts
        m = len(pts) if closed else len(pts) - 1
        u = np.linspace(0.0, m, samples + 1)
        self.table_u = u
        self.table_x = self._eval(u)
        seg = np.linalg.norm(np.diff(self.table_x, axis=0), axis=1)
        self.table_s = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(self.table_s[-1])

    def _eval(self, u: np.ndarray, derivative: bool = False) -> np.ndarray:
        u = np.atleast_1d(np.asarray(u, np.float64))
        p = self.control
        n = len(p)
        k = np.floor(u).astype(np.int64)
        if not self.closed:
            k = np.clip(k, 0, n - 2)
        f = (u - k)[:, None]

        def at(i):
            return p[i % n] if self.closed else p[np.clip(i, 0, n - 1)]

        p0, p1, p2, p3 = at(k - 1), at(k), at(k + 1), at(k + 2)
        if derivative:
            return 0.5 * ((-p0 + p2) + 2 * (2 * p0 - 5 * p1 + 4 * p2 - p3) * f
                          + 3 * (-p0 + 3 * p1 - 3 * p2 + p3) * f ** 2)
        return 0.5 * ((2 * p1) + (-p0 + p2) * f + (2 * p0 - 5 * p1 + 4 * p2 - p3) * f ** 2
                      + (-p0 + 3 * p1 - 3 * p2 + p3) * f ** 3)

    def _wrap(self, s):
        s = np.asarray(s, np.float64)
        return np.mod(s, self.length) if self.closed else np.clip(s, 0.0, self.length)

    def _param(self, s) -> np.ndarray:
        return np.interp(self._wrap(s), self.table_s, self.table_u)

    def position(self, s) -> np.ndarray:
        """Point(s) at arc length ``s`` [m] (wraps on closed paths); the curve itself is
        evaluated, only the arc length -> parameter map is tabulated."""
        x = self._eval(self._param(s))
        return x if np.ndim(s) else x[0]

    def tangent(self, s) -> np.ndarray:
        """Unit tangent(s) at arc length ``s`` (analytic derivative of the curve)."""
        d = self._eval(self._param(s), derivative=True)
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        return d if np.ndim(s) else d[0]


def yaw_quat(angle: float) -> np.ndarray:
    return quat_from_axis_angle((0.0, 1.0, 0.0), angle)


def heading_yaw(tangent) -> np.ndarray:
    """Yaw angle(s) about +y that turn +x onto the horizontal tangent."""
    t = np.asarray(tangent)
    return np.arctan2(-t[..., 2], t[..., 0])


@dataclass
class WheelSpec:
    name: str
    offset: tuple[float, float, float]  # hub in the chassis frame [m] (x forward, z left)


class CarRig:
    """Chassis + wheels in a scene graph, driven along a path with rolling wheels.

    The chassis frame: +x forward, +y up, +z to the left; the chassis node sits on the
    path (at ``ride_height``) and yaws with the tangent. Every wheel is three nodes:
    ``<w>_steer`` (hub offset, yaw = direction of the hub's velocity), ``<w>_spin``
    (rotation about the axle, +z, by -distance/radius) and ``<w>_geom`` (the wheel symbol
    instance: the unit cylinder turned onto the axle and scaled to radius and width).

    Args:
        graph: The graph to add the nodes to (the ``wheel`` and ``chassis`` prototypes
            must exist, or pass ``None`` to leave nodes without geometry).
        path: The :class:`CurvePath`.
        speed: Forward speed along the path [m/s] (``s = s0 + speed t``).
        speed_profile: Optional (times [s], speeds [m/s]) keys of a piecewise-linear
            speed; the distance is its exact integral (overrides ``speed``).
        wheel_spin_rate: Optional wheel angular speed [rad/s]: the lecture-notes view,
            forward motion determined by the wheels' rotation: speed = rate * radius
            for the rear axle's midpoint (overrides ``speed``).
        wheel_radius, wheel_width: [m].
        wheelbase, track: Axle distance and left-right hub distance [m]. The path point
            is the rear axle's midpoint, so the rear wheels never steer.
        body_size: Chassis box (length, height, width) [m].
    """

    def __init__(self, graph: SceneGraph, path: CurvePath, *, speed: float = 3.0,
                 wheel_radius: float = 0.35, wheel_width: float = 0.25, wheelbase: float = 2.6,
                 track: float = 1.6, body_size=(3.6, 0.8, 1.7), ride_height: float | None = None,
                 s0: float = 0.0, parent: int = -1, name: str = "car",
                 wheel_prototype: str | None = "wheel", body_prototype: str | None = "chassis",
                 samples: int = 8192, speed_profile=None,
                 wheel_spin_rate: float | None = None) -> None:
        if wheel_radius <= 0 or speed < 0:
            raise ValueError("car needs wheel_radius > 0 and speed >= 0")
        self.radius = float(wheel_radius)
        if wheel_spin_rate is not None:
            speed = float(wheel_spin_rate) * self.radius
        self.graph, self.path, self.speed, self.s0 = graph, path, float(speed), float(s0)
        self.profile = None
        if speed_profile is not None:
            ts, vs = (np.asarray(a, np.float64) for a in speed_profile)
            if ts.ndim != 1 or ts.shape != vs.shape or len(ts) < 1 or np.any(np.diff(ts) <= 0):
                raise ValueError("speed_profile needs increasing times and one speed per time")
            if np.any(vs < 0):
                raise ValueError("speed_profile speeds must be >= 0")
            # distance at each key: trapezoids; before the first key the first speed holds
            dist = np.concatenate([[0.0], np.cumsum(0.5 * (vs[1:] + vs[:-1]) * np.diff(ts))])
            self.profile = (ts, vs, dist)
        r = self.radius
        self.ride = r if ride_height is None else float(ride_height)
        L, H, W = body_size
        self.chassis = graph.add_node(name, parent=parent)
        graph.add_node(f"{name}_body", parent=self.chassis,
                       translate=(0.5 * wheelbase, 0.5 * H + 0.5 * r, 0.0), scale=(L, H, W),
                       prototype=body_prototype)
        self.wheels = [WheelSpec(f"{name}_wheel_rl", (0.0, 0.0, 0.5 * track)),
                       WheelSpec(f"{name}_wheel_rr", (0.0, 0.0, -0.5 * track)),
                       WheelSpec(f"{name}_wheel_fl", (wheelbase, 0.0, 0.5 * track)),
                       WheelSpec(f"{name}_wheel_fr", (wheelbase, 0.0, -0.5 * track))]
        self.steer_nodes, self.spin_nodes, self.geom_nodes = [], [], []
        axle = quat_from_axis_angle((1.0, 0.0, 0.0), 0.5 * np.pi)  # cylinder +y -> +z axle
        for w in self.wheels:
            st = graph.add_node(f"{w.name}_steer", parent=self.chassis, translate=w.offset)
            sp = graph.add_node(f"{w.name}_spin", parent=st)
            ge = graph.add_node(f"{w.name}_geom", parent=sp, orient=axle,
                                scale=(r, wheel_width, r), prototype=wheel_prototype)
            self.steer_nodes.append(st)
            self.spin_nodes.append(sp)
            self.geom_nodes.append(ge)
        self.nodes = [self.chassis, *self.steer_nodes, *self.spin_nodes]
        self._tables(samples)

    def _tables(self, samples: int) -> None:
        """Hub paths of every wheel over one lap: cumulative distance and steer angle."""
        p = self.path
        s = np.linspace(0.0, p.length, samples + 1)
        x = p.position(s)
        yaw = heading_yaw(p.tangent(s))
        c, sn = np.cos(yaw), np.sin(yaw)
        self.table_s = s
        self.hub_dist, self.hub_steer = [], []
        for w in self.wheels:
            ox, _, oz = w.offset
            # R_y(yaw) (ox, 0, oz) = (c ox + s oz, 0, -s ox + c oz)
            hub = x + np.stack([c * ox + sn * oz, np.zeros_like(s), -sn * ox + c * oz], 1)
            d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(hub, axis=0), axis=1))])
            vel = np.gradient(hub, s, axis=0)
            if p.closed:  # the curve is periodic: one-sided ends would bias the steer there
                vel[0] = vel[-1] = (hub[1] - hub[-2]) / (s[1] - s[0] + s[-1] - s[-2])
            # hub velocity in the chassis frame: R_y(-yaw) v
            lx = c * vel[:, 0] - sn * vel[:, 2]
            lz = sn * vel[:, 0] + c * vel[:, 2]
            self.hub_dist.append(d)
            self.hub_steer.append(np.arctan2(-lz, lx))

    def arc_length(self, t: float) -> float:
        """Distance along the path at time ``t`` [m] (the exact integral of the speed)."""
        if self.profile is None:
            return self.s0 + self.speed * t
        ts, vs, dist = self.profile
        # v(t) = vs[0] before the first key, piecewise linear between keys, vs[-1] after
        if t <= ts[0]:
            return self.s0 + vs[0] * t
        base = self.s0 + vs[0] * ts[0]
        if t >= ts[-1]:
            return base + dist[-1] + vs[-1] * (t - ts[-1])
        k = int(np.searchsorted(ts, t, side="right")) - 1
        u = t - ts[k]
        a = (vs[k + 1] - vs[k]) / (ts[k + 1] - ts[k])
        return base + dist[k] + vs[k] * u + 0.5 * a * u * u

    def __call__(self, graph: SceneGraph, t: float) -> None:
        s = self.arc_length(t)
        p = self.path
        if p.closed:
            laps, sl = divmod(s, p.length)
        else:
            laps, sl = 0.0, min(max(s, 0.0), p.length)
        pos = p.position(sl)
        yaw = float(heading_yaw(p.tangent(sl)))
        graph.translate[self.chassis] = pos + np.array([0.0, self.ride, 0.0])
        graph.orient[self.chassis] = yaw_quat(yaw)
        axis = np.array([0.0, 0.0, 1.0])
        for k in range(len(self.wheels)):
            dist = laps * self.hub_dist[k][-1] + np.interp(sl, self.table_s, self.hub_dist[k])
            steer = np.interp(sl, self.table_s, self.hub_steer[k])
            graph.orient[self.steer_nodes[k]] = yaw_quat(steer)
            graph.orient[self.spin_nodes[k]] = quat_from_axis_angle(axis, -dist / self.radius)


class LookAt:
    """Driver: orient ``node`` so that its -z axis points at ``target`` (a point [m] or a
    node index) with +y as close to world up as possible (cameras, spot lights)."""

    def __init__(self, node: int, target, *, up=(0.0, 1.0, 0.0)) -> None:
        self.node = int(node)
        self.target = target
        self.up = np.asarray(up, np.float64)
        self.nodes = [self.node]

    def __call__(self, graph: SceneGraph, t: float) -> None:
        tgt = (graph.world_of(self.target)[:3, 3] if isinstance(self.target, int)
               else np.asarray(self.target, np.float64))
        p = graph.parent[self.node]
        wp_ = np.eye(4) if p < 0 else graph.world_of(p)
        eye_local = graph.translate[self.node]
        eye = wp_[:3, :3] @ eye_local + wp_[:3, 3]
        f = tgt - eye
        if np.linalg.norm(f) == 0:
            return
        f /= np.linalg.norm(f)
        right = np.cross(f, self.up)
        if np.linalg.norm(right) < 1e-9:
            right = np.array([1.0, 0.0, 0.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, f)
        world_rot = np.stack([right, up, -f], 1)  # columns: x, y, z axes of the node
        pr = wp_[:3, :3]
        pr = pr / np.linalg.norm(pr, axis=0, keepdims=True)  # drop the parent's scale
        graph.orient[self.node] = quat_from_matrix(pr.T @ world_rot)


__all__ = ["Channel", "CurvePath", "CarRig", "LookAt", "slerp", "quat_mul", "INTERPOLATIONS"]
