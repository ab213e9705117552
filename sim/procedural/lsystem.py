"""Language-based models: an L-system rewriting engine and a 3-D turtle.

:class:`LSystem` rewrites an axiom in parallel for ``n`` iterations; a rule maps one
symbol to a successor, or to several weighted successors (stochastic: chosen per symbol
occurrence with a seeded generator, so the same seed gives the same string).

:func:`turtle` interprets a string with the classic 3-D commands (heading H, left L,
up U; Prusinkiewicz & Lindenmayer's conventions):

=====  ===========================================
F, G   move forward one step, drawing a segment
f      move forward without drawing
+ -    turn left / right by delta about U
& ^    pitch down / up by delta about L
\\ /    roll left / right by delta about H
|      turn around (180 deg about U)
[ ]    push / pop the turtle state
!      scale the segment radius by ``width_decay``
L      place a leaf (collected when ``leaves`` is given)
=====  ===========================================

The result is a list of :class:`Segment`s with parent links: a branch hierarchy where
each segment is a symbol instance with its own T.R.S (see :func:`add_to_graph`), not a
baked mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class LSystem:
    """An L-system: axiom, production rules, parallel rewriting.

    Args:
        axiom: Start string.
        rules: symbol -> successor string, or -> list of (successor, weight) pairs
            (stochastic rule; weights need not sum to 1).
        seed: Seed of the stochastic choices.

    Examples:
        >>> algae = LSystem("A", {"A": "AB", "B": "A"})
        >>> [len(algae.generate(n)) for n in range(7)]
        [1, 2, 3, 5, 8, 13, 21]
    """

    def __init__(self, axiom: str, rules: dict, *, seed: int = 0) -> None:
        if not axiom:
            raise ValueError("an L-system needs a non-empty axiom")
        self.axiom = axiom
        self.rules: dict[str, list[tuple[str, float]]] = {}
        for sym, succ in rules.items():
            if len(sym) != 1:
                raise ValueError(f"rule predecessor '{sym}' must be a single symbol")
            if isinstance(succ, str):
                self.rules[sym] = [(succ, 1.0)]
            else:
                opts = [(str(s), float(w)) for s, w in succ]
                if not opts or any(w < 0 for _, w in opts) or sum(w for _, w in opts) <= 0:
                    raise ValueError(f"stochastic rule for '{sym}' needs positive weights")
                self.rules[sym] = opts
        self.seed = int(seed)

    def step(self, s: str, rng: np.random.Generator) -> str:
        out = []
        for ch in s:
            opts = self.rules.get(ch)
            if opts is None:
                out.append(ch)
            elif len(opts) == 1:
                out.append(opts[0][0])
            else:
                w = np.array([o[1] for o in opts])
                out.append(opts[int(rng.choice(len(opts), p=w / w.sum()))][0])
        return "".join(out)

    def generate(self, iterations: int) -> str:
        """The string after ``iterations`` parallel rewrites (deterministic for a seed)."""
        if iterations < 0:
            raise ValueError("iterations must be >= 0")
        rng = np.random.default_rng(self.seed)
        s = self.axiom
        for _ in range(iterations):
            s = self.step(s, rng)
            if len(s) > 5_000_000:
                raise ValueError("L-system string exceeds 5 million symbols; use fewer iterations")
        return s


@dataclass
class Segment:
    """One drawn branch segment.

    Attributes:
        start, end: Endpoints [m] in the turtle's frame (the tree's local space).
        frame: 3x3 rotation whose columns are (H x U, H, U): the segment runs along column 1
            (+y of the prototype), so rotation R = frame maps the unit branch onto it.
        radius: [m].
        parent: Index of the segment this one grows from, or -1.
        depth: Bracket depth (branch order).
    """

    start: np.ndarray
    end: np.ndarray
    frame: np.ndarray
    radius: float
    parent: int
    depth: int


@dataclass
class Leaf:
    """A leaf placed by ``L``: position [m], turtle frame (as :class:`Segment`), and the
    segment it hangs on (-1: the root)."""

    position: np.ndarray
    frame: np.ndarray
    parent: int


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation matrix about a unit axis."""
    x, y, z = axis
    c, s = np.cos(angle), np.sin(angle)
    C = 1 - c
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


def turtle(commands: str, *, step: float = 1.0, angle: float = 25.0, radius: float = 0.05,
           width_decay: float = 0.7, length_decay: float = 1.0, origin=(0.0, 0.0, 0.0),
           heading=(0.0, 1.0, 0.0), left=(-1.0, 0.0, 0.0),
           leaves: list[Leaf] | None = None) -> list[Segment]:
    """Interpret ``commands`` with a 3-D turtle; returns the drawn segments in order.

    Args:
        step: Forward step [m]; angle: turn increment delta [deg].
        radius: Initial segment radius [m]; width_decay: factor of ``!`` and of ``[``.
        length_decay: Step factor applied at each ``[`` (shorter child branches).
        origin, heading, left: Initial position and turtle frame (H, L; U = H x L).
        leaves: A list that receives a :class:`Leaf` for every ``L`` (ignored if None).

    Examples:
        >>> segs = turtle("F+F", step=1.0, angle=90.0, heading=(1, 0, 0), left=(0, 1, 0))
        >>> [s.end.round(6).tolist() for s in segs]
        [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0]]
    """
    d = np.radians(angle)
    H = np.asarray(heading, np.float64)
    H = H / np.linalg.norm(H)
    L = np.asarray(left, np.float64)
    L = L - H * np.dot(L, H)
    L = L / np.linalg.norm(L)
    U = np.cross(H, L)
    pos = np.asarray(origin, np.float64)
    r, st = float(radius), float(step)
    last = -1
    depth = 0
    stack = []
    segs: list[Segment] = []

    def turn(axis_vec, a):
        nonlocal H, L, U
        R = _rot(axis_vec, a)
        H, L, U = R @ H, R @ L, R @ U

    for ch in commands:
        if ch in "FG":
            end = pos + H * st
            # columns (H x U, H, U): right-handed, +y of the prototype along H
            segs.append(Segment(pos.copy(), end, np.stack([np.cross(H, U), H, U], 1), r,
                                last, depth))
            last = len(segs) - 1
            pos = end
        elif ch == "f":
            pos = pos + H * st
        elif ch == "L":
            if leaves is not None:
                leaves.append(Leaf(pos.copy(), np.stack([np.cross(H, U), H, U], 1), last))
        elif ch == "+":
            turn(U, d)
        elif ch == "-":
            turn(U, -d)
        elif ch == "&":
            turn(L, d)
        elif ch == "^":
            turn(L, -d)
        elif ch == "\\":
            turn(H, d)
        elif ch == "/":
            turn(H, -d)
        elif ch == "|":
            turn(U, np.pi)
        elif ch == "!":
            r *= width_decay
        elif ch == "[":
            stack.append((pos.copy(), H.copy(), L.copy(), U.copy(), r, st, last, depth))
            r *= width_decay
            st *= length_decay
            depth += 1
        elif ch == "]":
            if not stack:
                raise ValueError("unbalanced ']' in turtle commands")
            pos, H, L, U, r, st, last, depth = stack.pop()
    return segs


def add_to_graph(graph, segments: list[Segment], *, parent: int = -1, prefix: str = "seg",
                 prototype: str | None = "branch", leaves: list[Leaf] | None = None,
                 leaf_prototype: str | None = "leaf", leaf_size: float = 0.15) -> list[int]:
    """Add a branch hierarchy to a :class:`~sim.procedural.SceneGraph`.

    Each segment becomes a joint node (local T.R relative to its parent segment's joint,
    no scale, so children never inherit a non-uniform scale) and a geometry child node
    (the unit prototype cylinder, T = (0, len/2, 0), S = (radius, len, radius)).
    Leaves become nodes under the joint of the segment they hang on, instancing
    ``leaf_prototype`` (the unit sphere) flattened to (size, size/2, size).
    Returns the joint node indices, one per segment.
    """
    from .scenegraph import quat_from_matrix

    joints: list[int] = []
    for k, s in enumerate(segments):
        Rw = s.frame
        if s.parent < 0:
            pr, pt = np.eye(3), np.zeros(3)
            par = parent
        else:
            ps = segments[s.parent]
            pr, pt = ps.frame, ps.start
            par = joints[s.parent]
        t_local = pr.T @ (s.start - pt)
        q_local = quat_from_matrix(pr.T @ Rw)
        j = graph.add_node(f"{prefix}{k}", parent=par, translate=t_local, orient=q_local)
        length = float(np.linalg.norm(s.end - s.start))
        graph.add_node(f"{prefix}{k}_geom", parent=j, translate=(0.0, 0.5 * length, 0.0),
                       scale=(s.radius, length, s.radius), prototype=prototype)
        joints.append(j)
    for k, lf in enumerate(leaves or ()):
        if lf.parent < 0:
            pr, pt, par = np.eye(3), np.zeros(3), parent
        else:
            ps = segments[lf.parent]
            pr, pt, par = ps.frame, ps.start, joints[lf.parent]
        graph.add_node(f"{prefix}leaf{k}", parent=par, translate=pr.T @ (lf.position - pt),
                       orient=quat_from_matrix(pr.T @ lf.frame),
                       scale=(leaf_size, 0.5 * leaf_size, leaf_size), prototype=leaf_prototype)
    return joints
