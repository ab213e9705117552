"""L-systems: known strings, stochastic determinism, hand-computed turtle geometry, and the
branch hierarchy as scene-graph instances."""

from __future__ import annotations

import numpy as np
import pytest

from sim.procedural import LSystem, SceneGraph, add_to_graph, turtle
from sim.procedural.scenegraph import Prototype


def test_algae_lengths_are_fibonacci():
    algae = LSystem("A", {"A": "AB", "B": "A"})
    assert algae.generate(0) == "A"
    assert algae.generate(4) == "ABAABABA"
    lengths = [len(algae.generate(n)) for n in range(12)]
    fib = [1, 2]
    while len(fib) < 12:
        fib.append(fib[-1] + fib[-2])
    assert lengths == fib


def test_koch_and_brackets_pass_through():
    koch = LSystem("F", {"F": "F+F-F-F+F"})
    s = koch.generate(2)
    assert s.count("F") == 25 and len(s) == 25 + 4 * 5 + 4
    plant = LSystem("X", {"X": "F[+X]F[-X]+X", "F": "FF"})
    assert plant.generate(1) == "F[+X]F[-X]+X"
    assert plant.generate(2).startswith("FF[+F[+X]F[-X]+X]")


def test_stochastic_rules_are_seeded():
    rules = {"F": [("F[+F]", 0.5), ("F[-F]", 0.5)]}
    a = LSystem("FFFFFF", rules, seed=3).generate(3)
    b = LSystem("FFFFFF", rules, seed=3).generate(3)
    c = LSystem("FFFFFF", rules, seed=4).generate(3)
    assert a == b and a != c
    assert "+" in a and "-" in a  # both successors occur
    with pytest.raises(ValueError, match="positive weights"):
        LSystem("F", {"F": [("F", 0.0)]})


def test_turtle_planar_endpoints_by_hand():
    # heading +x, left +y, up = H x L = +z: '+' turns left about U in the x-y plane
    segs = turtle("F+F+F-F", step=2.0, angle=90.0, heading=(1, 0, 0), left=(0, 1, 0))
    ends = np.array([s.end for s in segs])
    np.testing.assert_allclose(ends, [[2, 0, 0], [2, 2, 0], [0, 2, 0], [0, 4, 0]], atol=1e-12)
    assert [s.parent for s in segs] == [-1, 0, 1, 2]


def test_turtle_3d_turns_and_stack_by_hand():
    # heading +y, left -x, up = H x L = +z
    segs = turtle("F[&F]F[/+F]f\\F", step=1.0, angle=90.0, radius=0.1, width_decay=0.5)
    ends = np.array([s.end for s in segs]).round(12)
    # H = +y, L = -x, U = H x L = +z.  F: (0,0,0) -> (0,1,0).
    # [&F]: '&' pitches about L = -x by +90 deg: R_x(-90) y = -z, so F ends at (0,1,-1).
    # ']' restores (0,1,0) and H = +y; F ends at (0,2,0).
    # [/+F]: '/' rolls about H by -90 deg: U = R_y(-90) z = -x; '+' yaws about U = -x by
    # +90 deg: R_x(-90) y = -z, so F ends at (0,2,-1).
    np.testing.assert_allclose(ends[0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(ends[1], [0, 1, -1], atol=1e-12)
    np.testing.assert_allclose(ends[2], [0, 2, 0], atol=1e-12)
    np.testing.assert_allclose(ends[3], [0, 2, -1], atol=1e-12)
    # ']' restores (0,2,0); 'f' moves to (0,3,0) undrawn; '\\' rolls (heading unchanged)
    np.testing.assert_allclose(segs[4].start, [0, 3, 0], atol=1e-12)
    np.testing.assert_allclose(ends[4], [0, 4, 0], atol=1e-12)
    assert segs[1].parent == 0 and segs[2].parent == 0 and segs[3].parent == 2
    assert segs[4].parent == 2
    np.testing.assert_allclose([s.radius for s in segs], [0.1, 0.05, 0.1, 0.05, 0.1])
    for s in segs:  # frames are rotations with +y along the segment
        np.testing.assert_allclose(s.frame.T @ s.frame, np.eye(3), atol=1e-12)
        assert np.linalg.det(s.frame) == pytest.approx(1.0)
        d = (s.end - s.start) / np.linalg.norm(s.end - s.start)
        np.testing.assert_allclose(s.frame[:, 1], d, atol=1e-12)


def test_unbalanced_bracket_is_an_error():
    with pytest.raises(ValueError, match="unbalanced"):
        turtle("F]")


def test_segments_become_instances_whose_world_matrices_map_the_unit_branch(device):
    s = LSystem("F", {"F": "F[+F]F[-F][&F]"}, seed=0).generate(2)
    segs = turtle(s, step=0.5, angle=30.0, radius=0.1, width_decay=0.7, length_decay=0.8)
    g = SceneGraph()
    g.add_prototype(Prototype("branch", "cylinder"))
    root = g.add_node("tree", translate=(3.0, 1.0, -2.0),
                      orient=(0.0, np.sin(0.4), 0.0, np.cos(0.4)), scale=(2.0, 2.0, 2.0))
    add_to_graph(g, segs, parent=root, prototype="branch")
    g.finalize(device=device)
    assert len(g.instances[0]) == len(segs)  # one symbol, one instance per segment
    W = g.world_numpy().astype(np.float64)
    Wr = g.world_reference()
    np.testing.assert_allclose(W, Wr, atol=2e-5)
    root_m = Wr[root]
    for k, node in enumerate(g.instances[0]):
        # the unit cylinder's axis ends (0, -1/2, 0), (0, 1/2, 0) land on the segment ends
        a = Wr[node] @ [0, -0.5, 0, 1]
        b = Wr[node] @ [0, 0.5, 0, 1]
        np.testing.assert_allclose(a, root_m @ [*segs[k].start, 1], atol=1e-9)
        np.testing.assert_allclose(b, root_m @ [*segs[k].end, 1], atol=1e-9)
        # a unit radial vector is scaled by radius (times the tree's uniform scale 2)
        r = np.linalg.norm(Wr[node][:3, 0])
        assert r == pytest.approx(2.0 * segs[k].radius)


def test_leaves_hang_on_their_segments_in_the_graph(device):
    leaves = []
    segs = turtle("F[+FL]FL", step=1.0, angle=90.0, heading=(1, 0, 0), left=(0, 1, 0),
                  leaves=leaves)
    # H = +x, U = +z: '+' turns to +y. Leaves at the branch tip (1,1,0) and the top (2,0,0)
    np.testing.assert_allclose([lf.position for lf in leaves], [[1, 1, 0], [2, 0, 0]], atol=1e-12)
    assert [lf.parent for lf in leaves] == [1, 2]
    g = SceneGraph()
    g.add_prototype(Prototype("branch", "cylinder"))
    g.add_prototype(Prototype("leaf", "sphere"))
    root = g.add_node("tree", translate=(0.0, 5.0, 0.0))
    add_to_graph(g, segs, parent=root, leaves=leaves, leaf_size=0.2)
    g.finalize(device=device)
    W = g.world_numpy()
    leaf_nodes = g.instances[1]
    assert len(leaf_nodes) == 2
    np.testing.assert_allclose(W[leaf_nodes][:, :3, 3], [[1, 6, 0], [2, 5, 0]], atol=1e-5)
    # the leaf's parent is the joint of the segment it hangs on
    assert [g.names[g.parent[n]] for n in leaf_nodes] == ["seg1", "seg2"]
