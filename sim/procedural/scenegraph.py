"""Scene graph: nodes with local T.R.S, a left-child right-sibling tree, world matrices.

Each node carries a local translation t [m], a unit quaternion q = (x, y, z, w) and a
scale s; its local matrix is M = T(t) R(q) S(s) (column vectors, p' = M p) and its world
matrix is W = W_parent M. The tree is stored as left-child right-sibling (``first_child``,
``next_sibling``), and nodes are numbered parents-before-children (a node's parent must
exist when the node is added), so the flattened arrays are already in a valid update order.

Two evaluations give the same matrices:

* :meth:`SceneGraph.world_reference` -- the textbook stack-based preorder traversal in
  Python (the oracle; one 4x4 product per node on the host);
* :meth:`SceneGraph.update` -- the fast path: one Warp kernel computes every local matrix,
  then one launch per depth level composes W = W_parent M for all nodes of that level.

Geometry is referenced through a symbol-instance table: a node names a prototype (one
mesh: "cylinder", "cube", ...) and :attr:`SceneGraph.instances` lists, per prototype, the
nodes that instance it; :meth:`instance_matrices` gathers their world matrices into one
``wp.array(mat44)`` per prototype, which frontends draw as instanced meshes.

Animation: :class:`~sim.procedural.animation.Channel` keyframes and procedural drivers
(callables ``driver(graph, t)``) pose the local T.R.S at a time; the graph is a core
Controller whose ``post_frame`` poses it at the frame's end time and updates the matrices.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import warp as wp

from ..schema import NAME_PATTERN as _NAME
from . import _graph_kernels as GK


# -- quaternion and T.R.S helpers (NumPy, (x, y, z, w)) --------------------------------
def quat_from_axis_angle(axis, angle: float) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation by ``angle`` [rad] about ``axis``."""
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    h = 0.5 * float(angle)
    return np.array([*(a * np.sin(h)), np.cos(h)])


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product a * b (rotate by b, then by a)."""
    x1, y1, z1, w1 = a
    x2, y2, z2, w2 = b
    return np.array([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                     w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])


def quat_to_matrix(q) -> np.ndarray:
    """3x3 rotation matrix of the unit quaternion (x, y, z, w)."""
    x, y, z, w = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quat_from_matrix(m) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a 3x3 rotation matrix (Shepperd's method)."""
    m = np.asarray(m, np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def trs_matrix(t, q, s) -> np.ndarray:
    """4x4 M = T(t) R(q) S(s) in float64."""
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(q) * np.asarray(s, np.float64)[None, :]
    m[:3, 3] = t
    return m


@dataclass
class Prototype:
    """One entry of the symbol table: a mesh every instancing node shares.

    Attributes:
        name: ASCII name ("wheel", "branch", ...).
        shape: Primitive kind the frontend builds, all centred on the origin: "cylinder"
            (unit radius, unit height along +y), "cube" (unit edge), "sphere" (unit
            radius), "cone" (unit radius, unit height, apex at +y), or "mesh" (``points``
            / ``indices`` given).
        material: Material name in the look.
        points, indices: Host arrays for shape "mesh".
    """

    name: str
    shape: str = "cube"
    material: str | None = None
    points: np.ndarray | None = None
    indices: np.ndarray | None = None


@dataclass
class CameraNode:
    """A camera attached to a node: eye = W (0,0,0), view along W's -z, up = W's +y."""

    node: int
    fov_y: float | None = None


class SceneGraph:
    """A tree of T.R.S nodes with a symbol-instance table and animation.

    Examples:
        >>> import numpy as np
        >>> from sim.procedural import SceneGraph
        >>> g = SceneGraph()
        >>> root = g.add_node("root", translate=(1.0, 0.0, 0.0))
        >>> kid = g.add_node("kid", parent=root, translate=(0.0, 2.0, 0.0))
        >>> g.world_reference()[kid][:3, 3].tolist()
        [1.0, 2.0, 0.0]
    """

    def __init__(self, name: str = "graph") -> None:
        self.name = name
        self.names: list[str] = []
        self.parent: list[int] = []
        self.first_child: list[int] = []
        self.next_sibling: list[int] = []
        self._last_child: list[int] = []
        self.depth: list[int] = []
        self.prototype_of: list[int] = []
        self._t: list[np.ndarray] = []
        self._q: list[np.ndarray] = []
        self._s: list[np.ndarray] = []
        self.prototypes: list[Prototype] = []
        self.channels: list[Any] = []
        self.drivers: list[Callable[[SceneGraph, float], None]] = []
        self.cameras: dict[str, CameraNode] = {}
        self.lights: dict[str, int] = {}  # light name in the look -> node
        self.animated: np.ndarray | None = None
        self.device = None
        self.time = 0.0
        self.version = 0  # bumped by every update(): frontends re-snapshot world_wp then
        self._finalized = False

    # -- building ----------------------------------------------------------------------
    @property
    def node_count(self) -> int:
        return len(self.parent)

    def add_prototype(self, proto: Prototype) -> int:
        if any(p.name == proto.name for p in self.prototypes):
            raise ValueError(f"prototype '{proto.name}' defined twice")
        self.prototypes.append(proto)
        return len(self.prototypes) - 1

    def prototype_index(self, name: str) -> int:
        for i, p in enumerate(self.prototypes):
            if p.name == name:
                return i
        known = ", ".join(p.name for p in self.prototypes) or "none"
        raise KeyError(f"unknown prototype '{name}' (defined: {known})")

    def add_node(self, name: str, *, parent: int = -1, translate=(0.0, 0.0, 0.0),
                 orient=(0.0, 0.0, 0.0, 1.0), scale=(1.0, 1.0, 1.0),
                 prototype: str | int | None = None) -> int:
        """Append a node under ``parent`` (-1: a root); returns its index.

        Args:
            translate: Local translation [m].
            orient: Local rotation, unit quaternion (x, y, z, w).
            scale: Local scale (non-uniform allowed).
            prototype: Prototype name or index this node instances, or None.
        """
        if not _NAME.match(name):
            raise ValueError(f"node name '{name}' must be an ASCII identifier")
        n = self.node_count
        parent = int(parent)
        if parent >= n or parent < -1:
            raise ValueError(f"node '{name}': parent {parent} does not exist (parents first)")
        q = np.asarray(orient, np.float64)
        if q.shape != (4,) or not np.linalg.norm(q) > 0:
            raise ValueError(f"node '{name}': orient must be a nonzero quaternion (x, y, z, w)")
        proto = -1
        if prototype is not None:
            proto = prototype if isinstance(prototype, int) else self.prototype_index(prototype)
        self.names.append(name)
        self.parent.append(parent)
        self.first_child.append(-1)
        self.next_sibling.append(-1)
        self._last_child.append(-1)
        self.depth.append(0 if parent < 0 else self.depth[parent] + 1)
        self.prototype_of.append(proto)
        self._t.append(np.asarray(translate, np.float64).copy())
        self._q.append(q / np.linalg.norm(q))
        self._s.append(np.asarray(scale, np.float64).copy())
        if parent >= 0:  # link into the left-child right-sibling lists
            last = self._last_child[parent]
            if last < 0:
                self.first_child[parent] = n
            else:
                self.next_sibling[last] = n
            self._last_child[parent] = n
        return n

    def find(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no node named '{name}'") from None

    @property
    def roots(self) -> list[int]:
        return [i for i, p in enumerate(self.parent) if p < 0]

    # -- local T.R.S (host, what channels write) ---------------------------------------
    @property
    def translate(self) -> np.ndarray:
        return self._T

    @property
    def orient(self) -> np.ndarray:
        return self._Q

    @property
    def scale(self) -> np.ndarray:
        return self._S

    def _pack(self) -> None:
        n = self.node_count
        self._T = np.array(self._t, np.float64).reshape(n, 3)
        self._Q = np.array(self._q, np.float64).reshape(n, 4)
        self._S = np.array(self._s, np.float64).reshape(n, 3)
        self._rest = (self._T.copy(), self._Q.copy(), self._S.copy())
        self.parent_np = np.asarray(self.parent, np.int32)
        self.prototype_np = np.asarray(self.prototype_of, np.int32)
        self.instances = [np.flatnonzero(self.prototype_np == k).astype(np.int32)
                          for k in range(len(self.prototypes))]

    def local_matrix(self, i: int) -> np.ndarray:
        return trs_matrix(self._T[i], self._Q[i], self._S[i])

    # -- the reference: stack-based preorder traversal ---------------------------------
    def world_reference(self) -> np.ndarray:
        """World matrices (N, 4, 4) float64 by a stack-based preorder traversal of the
        left-child right-sibling tree (the textbook algorithm; host Python)."""
        if not hasattr(self, "_T") or self._T.shape[0] != self.node_count:
            self._pack()
        world = np.zeros((self.node_count, 4, 4))
        for root in self.roots:
            # visiting a node pushes its right sibling (same parent matrix) and then its
            # first child (this node's matrix), so a subtree is finished before a sibling
            stack: list[tuple[int, np.ndarray]] = [(root, np.eye(4))]
            while stack:
                node, above = stack.pop()
                w = above @ self.local_matrix(node)
                world[node] = w
                sib = self.next_sibling[node]
                if sib >= 0:
                    stack.append((sib, above))
                kid = self.first_child[node]
                if kid >= 0:
                    stack.append((kid, w))
        return world

    # -- the fast path: Warp kernels over the flattened tree ---------------------------
    def finalize(self, model=None, *, device=None) -> None:
        """Allocate the device arrays (Controller hook; ``device`` for standalone use)."""
        self.device = wp.get_device(model.device if model is not None else device)
        self._pack()
        n = self.node_count
        order = np.argsort(np.asarray(self.depth, np.int64), kind="stable").astype(np.int32)
        depth = np.asarray(self.depth, np.int64)
        counts = np.bincount(depth, minlength=1) if n else np.zeros(0, np.int64)
        self.level_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        with wp.ScopedDevice(self.device):
            self.order_wp = wp.array(order, dtype=wp.int32)
            self.parent_wp = wp.array(self.parent_np, dtype=wp.int32)
            self.t_wp = wp.zeros(n, dtype=wp.vec3)
            self.q_wp = wp.zeros(n, dtype=wp.quat)
            self.s_wp = wp.zeros(n, dtype=wp.vec3)
            self.local_wp = wp.zeros(n, dtype=wp.mat44)
            self.world_wp = wp.zeros(n, dtype=wp.mat44)
            self.instance_index = [wp.array(ix, dtype=wp.int32) for ix in self.instances]
            self.instance_world = [wp.zeros(len(ix), dtype=wp.mat44) for ix in self.instances]
        animated = np.zeros(n, bool)
        for ch in self.channels:
            animated[ch.node] = True
        for drv in self.drivers:
            for i in getattr(drv, "nodes", ()):
                animated[i] = True
        self.animated = animated
        self._finalized = True
        self.pose(0.0)
        self.update()

    def upload_local(self) -> None:
        """Copy the host T.R.S to the device (small: done once per frame, not per substep)."""
        self.t_wp.assign(self._T.astype(np.float32))
        self.q_wp.assign(self._Q.astype(np.float32))
        self.s_wp.assign(self._S.astype(np.float32))

    def update(self, *, upload: bool = True) -> wp.array:
        """World matrices on the device: local T.R.S -> M, then W = W_parent M level by
        level (one launch per depth). Also refreshes the per-prototype instance blocks."""
        if not self._finalized:
            raise RuntimeError("SceneGraph.update() before finalize()")
        n = self.node_count
        if n == 0:
            return self.world_wp
        if upload:
            self.upload_local()
        d = self.device
        wp.launch(GK.local_matrices, dim=n, inputs=[self.t_wp, self.q_wp, self.s_wp],
                  outputs=[self.local_wp], device=d)
        for lv in range(len(self.level_start) - 1):
            a, b = int(self.level_start[lv]), int(self.level_start[lv + 1])
            wp.launch(GK.world_level, dim=b - a,
                      inputs=[self.order_wp, a, self.parent_wp, self.local_wp],
                      outputs=[self.world_wp], device=d)
        for idx, out in zip(self.instance_index, self.instance_world, strict=True):
            if idx.shape[0]:
                wp.launch(GK.gather_matrices, dim=idx.shape[0], inputs=[self.world_wp, idx],
                          outputs=[out], device=d)
        self.version += 1
        return self.world_wp

    def world_numpy(self) -> np.ndarray:
        """(N, 4, 4) float32 world matrices from the device (synchronizes). A host copy:
        on the CPU ``wp.array.numpy()`` is a view the next :meth:`update` overwrites."""
        return self.world_wp.numpy().reshape(-1, 4, 4).copy()

    def instance_world_at(self, t: float, out: list[wp.array]) -> None:
        """The per-prototype instance matrices at time ``t`` [s] into ``out`` (one array per
        prototype, as :attr:`instance_world`), e.g. the previous frame's for motion blur.
        The graph is posed at ``t`` and updated, the blocks copied (device to device), then
        posed and updated again at its own time: its arrays end as they were."""
        now = self.time
        self.pose(t)
        self.update()
        for src, dst in zip(self.instance_world, out, strict=True):
            if src.shape[0]:
                wp.copy(dst, src)
        self.pose(now)
        self.update()

    def moving_prototypes(self) -> np.ndarray:
        """Per prototype: whether any of its instances moves (an animated node or one with
        an animated ancestor)."""
        moves = np.zeros(self.node_count, bool) if self.animated is None else \
            np.asarray(self.animated, bool).copy()
        for i in np.argsort(np.asarray(self.depth, np.int64), kind="stable"):
            p = self.parent[i]
            if p >= 0 and moves[p]:
                moves[i] = True
        return np.array([bool(moves[ix].any()) for ix in self.instances], bool)

    def instance_matrices(self, prototype: str | int) -> wp.array:
        k = prototype if isinstance(prototype, int) else self.prototype_index(prototype)
        return self.instance_world[k]

    # -- animation ---------------------------------------------------------------------
    def add_channel(self, channel) -> None:
        if not 0 <= channel.node < self.node_count:
            raise ValueError(f"channel targets node {channel.node}, which does not exist")
        self.channels.append(channel)

    def add_driver(self, driver: Callable[[SceneGraph, float], None]) -> None:
        self.drivers.append(driver)

    def pose(self, t: float) -> None:
        """Set the local T.R.S of every animated node to its value at time ``t`` [s]."""
        if not hasattr(self, "_T") or self._T.shape[0] != self.node_count:
            self._pack()
        for ch in self.channels:
            ch.apply(self, t)
        for drv in self.drivers:
            drv(self, t)
        self.time = float(t)

    def world_at(self, t: float) -> np.ndarray:
        """Reference world matrices at time ``t`` (poses the graph; host traversal)."""
        self.pose(t)
        return self.world_reference()

    def camera_eye_target_up(self, name: str, t: float | None = None):
        """(eye, target, up) of a camera node from the current (or ``t``) pose."""
        cam = self.cameras[name]
        if t is not None:
            self.pose(t)
        w = self.world_of(cam.node)
        eye = w[:3, 3]
        fwd = -w[:3, 2] / np.linalg.norm(w[:3, 2])
        up = w[:3, 1] / np.linalg.norm(w[:3, 1])
        return tuple(eye), tuple(eye + fwd), tuple(up)

    def world_of(self, i: int) -> np.ndarray:
        """World matrix (4, 4) float64 of node ``i`` from the current host pose (the
        product of the local matrices from its root down; no device read). Emitters,
        look-at drivers, camera and light nodes use it once per frame."""
        w = np.eye(4)
        chain = []
        while i >= 0:
            chain.append(i)
            i = self.parent[i]
        for j in reversed(chain):
            w = w @ self.local_matrix(j)
        return w

    # -- Controller hooks ----------------------------------------------------------------
    def pre_frame(self, model, state, time: float, frame_dt: float) -> None:
        pass

    def post_frame(self, model, state, time: float) -> None:
        if self.channels or self.drivers:
            self.pose(time)
            self.update()

    def state_dict(self) -> dict:
        return {"time": self.time}

    def load_state_dict(self, d: dict) -> None:
        self.pose(float(d["time"]))
        if self._finalized:
            self.update()


def random_tree(n: int, *, seed: int = 0) -> SceneGraph:
    """A random graph of ``n`` nodes (parents before children) with random T.R.S
    including non-uniform scales, for tests and benchmarks. Built with NumPy, not one
    ``add_node`` call per node, so 10^6 nodes take a second."""
    rng = np.random.default_rng(seed)
    g = SceneGraph("random")
    parent = np.full(n, -1, np.int64)
    if n > 1:
        # each node's parent is a random earlier node, biased to recent ones (deeper trees)
        k = np.arange(1, n)
        back = np.minimum(k, rng.geometric(0.3, size=n - 1))
        parent[1:] = k - back
        parent[1:][rng.random(n - 1) < 0.05] = -1  # a few extra roots
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    t = rng.uniform(-1, 1, (n, 3))
    s = rng.uniform(0.5, 1.5, (n, 3))
    g.names = [f"n{i}" for i in range(n)]
    g.parent = parent.astype(int).tolist()
    depth = np.zeros(n, np.int64)
    for i in range(1, n):  # O(n) host loop, fine for the sizes used
        p = parent[i]
        depth[i] = 0 if p < 0 else depth[p] + 1
    g.depth = depth.tolist()
    fc = np.full(n, -1, np.int64)
    ns = np.full(n, -1, np.int64)
    last = np.full(n, -1, np.int64)
    for i in range(n):
        p = parent[i]
        if p >= 0:
            if last[p] < 0:
                fc[p] = i
            else:
                ns[last[p]] = i
            last[p] = i
    g.first_child, g.next_sibling, g._last_child = fc.tolist(), ns.tolist(), last.tolist()
    g.prototype_of = [-1] * n
    g._t, g._q, g._s = list(t), list(q), list(s)
    g._pack()
    return g
