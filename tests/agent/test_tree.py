"""ISM hierarchy: reachability, level partition, the bolt's tree (paper (17)), cycles,
isolated actions, a published level partition, and config errors."""

from __future__ import annotations

import numpy as np
import pytest

from agent.tree import (
    BOLT_ACTIONS,
    BOLT_ADJACENCY,
    BOLT_EDGES,
    ProbabilisticTree,
    antecedent_set,
    bolt_tree,
    level_partition,
    reachability,
    reachable_set,
)
from twin.actions import TREE_ACTIONS, TREE_PATHS

# --- the bolt (paper section 5, result (17)) ----------------------------------------------


def test_bolt_tree_is_the_papers_F_in_tree_paths_order() -> None:
    tree = bolt_tree()
    assert tree.levels == (("a_x", "a_y"), ("M_x", "M_y", "T_x", "T_y"))
    children: dict[str, set[str]] = {}
    for parent, child in tree.edges:
        children.setdefault(parent, set()).add(child)
    # (17): F = {a_x -> {M_y, T_x}; a_y -> {M_x, T_y}}
    assert children == {"a_x": {"M_y", "T_x"}, "a_y": {"M_x", "T_y"}}
    assert tree.paths() == TREE_PATHS
    assert len(tree.paths()) == 4  # reduced from the 6 primitive actions
    # One leaf under each root per step: (M_y|T_x) x (M_x|T_y), the env's tree actions.
    assert tree.actions_per_root() == TREE_ACTIONS
    assert tree.roots == ("a_x", "a_y")
    assert tree.leaves == ("M_x", "M_y", "T_x", "T_y")
    assert tree.cycles == ()


def test_bolt_matrices() -> None:
    assert BOLT_ACTIONS == ("a_x", "a_y", "M_x", "M_y", "T_x", "T_y")
    idx = {a: i for i, a in enumerate(BOLT_ACTIONS)}
    expected = np.zeros((6, 6), dtype=bool)
    for i, j in [("M_y", "a_x"), ("T_x", "a_x"), ("M_x", "a_y"), ("T_y", "a_y")]:
        expected[idx[i], idx[j]] = True
    np.testing.assert_array_equal(BOLT_ADJACENCY, expected)
    # No chain longer than one link: C = B + I.
    np.testing.assert_array_equal(bolt_tree().reachability, expected | np.eye(6, dtype=bool))
    # R(a_x) = {a_x}, Q(a_x) = {a_x, M_y, T_x}: R ∩ Q = R, so a_x is on level 1 (a root).
    c = bolt_tree().reachability
    assert reachable_set(c, idx["a_x"]) == {idx["a_x"]}
    assert antecedent_set(c, idx["a_x"]) == {idx["a_x"], idx["M_y"], idx["T_x"]}
    assert not BOLT_ADJACENCY.flags.writeable


def test_bolt_from_config_edges_and_adjacency_agree() -> None:
    by_edges = ProbabilisticTree.from_config(
        {"actions": list(BOLT_ACTIONS), "edges": [list(e) for e in BOLT_EDGES]})
    by_matrix = ProbabilisticTree.from_config(
        {"actions": list(BOLT_ACTIONS), "adjacency": BOLT_ADJACENCY.astype(int).tolist()})
    assert by_edges.paths() == by_matrix.paths() == TREE_PATHS


# --- reachability and levels by hand -----------------------------------------------------


def test_reachability_of_a_chain_by_hand() -> None:
    # 3 -> 0 -> 1 -> 2 (B[i, j] = 1: i leads to j). By hand: R(0) = {0, 1, 2},
    # R(1) = {1, 2}, R(2) = {2}, R(3) = {0, 1, 2, 3}.
    b = np.array([[0, 1, 0, 0],
                  [0, 0, 1, 0],
                  [0, 0, 0, 0],
                  [1, 0, 0, 0]])
    hand = np.array([[1, 1, 1, 0],
                     [0, 1, 1, 0],
                     [0, 0, 1, 0],
                     [1, 1, 1, 1]], dtype=bool)
    np.testing.assert_array_equal(reachability(b), hand)
    # (B + I)^2 still lacks 3 -> 2 (three links); (B + I)^3 is the fixed point.
    bi = b + np.eye(4, dtype=int)
    assert not (np.linalg.matrix_power(bi, 2) > 0)[3, 2]
    np.testing.assert_array_equal(np.linalg.matrix_power(bi, 3) > 0, hand)
    np.testing.assert_array_equal(reachability(hand), hand)  # idempotent
    assert reachable_set(hand, 3) == {0, 1, 2, 3}
    assert antecedent_set(hand, 1) == {0, 1, 3}
    # Level 1: R(2) = {2} ⊆ Q(2); then 1, then 0, then 3.
    assert level_partition(hand) == [[2], [1], [0], [3]]


def test_divisibility_example() -> None:
    # Warfield's relation "divides" on {1, 2, 3, 4}, whose reachability matrix is printed in
    # Dialogic Design Science, "Partitioning of an Element"
    # (http://www.dialogicdesignscience.info/w/Partitioning_of_an_Element):
    #   [[1,1,1,1],[0,1,0,1],[0,0,1,0],[0,0,0,1]]  ("each number divides itself").
    # From the direct links 1|2, 1|3, 2|4 the closure adds 1|4 (via 2).
    b = np.zeros((4, 4), dtype=int)
    for i, j in [(1, 2), (1, 3), (2, 4)]:
        b[i - 1, j - 1] = 1
    printed = np.array([[1, 1, 1, 1], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=bool)
    np.testing.assert_array_equal(reachability(b), printed)
    # Levels by hand. R(3) = {3}, Q(3) = {1, 3}; R(4) = {4}, Q(4) = {1, 2, 4}: level 1 is
    # {3, 4}. Without them R(2) = {2}, Q(2) = {1, 2}: level 2 is {2}; level 3 is {1}.
    assert level_partition(printed) == [[2, 3], [1], [0]]
    tree = ProbabilisticTree.from_adjacency(["1", "2", "3", "4"], b)
    assert tree.edges == (("2", "1"), ("3", "1"), ("4", "2"))  # 1|4 is implied, not a link
    assert tree.paths() == (("3", "1"), ("4", "2", "1"))


# SciTePress 2021, paper 103153, Table 3 "Final reachability matrix" (16 causes C1..C16;
# the paper's 1* entries, added for transitivity, are 1 here) and Table 4 "Level
# partitioning results": https://scitepress.org/PublishedPapers/2021/103153/pdf/index.html
# Our copy of Table 4 is cut off after C14; C15's row reaches only itself, so R = {15} and
# it is on level 1 whatever the procedure.
SCITEPRESS_FRM = np.array([
    [1, 1, 0, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0],
    [1, 1, 0, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0],
    [1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0],
    [1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0],
    [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0],
    [1, 0, 0, 1, 0, 1, 1, 0, 0, 1, 0, 1, 1, 1, 1, 0],
    [1, 0, 0, 1, 0, 1, 1, 0, 0, 1, 1, 1, 1, 1, 1, 0],
    [1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0],
    [1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0],
    [1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0],
    [1, 0, 0, 1, 0, 0, 1, 0, 0, 1, 1, 1, 1, 1, 1, 0],
    [1, 0, 0, 1, 0, 0, 1, 0, 0, 1, 0, 1, 1, 1, 1, 0],
    [1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0],
    [1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0],
    [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0],
    [1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1],
])
SCITEPRESS_LEVELS = {1: 2, 2: 4, 3: 5, 4: 2, 5: 6, 6: 3, 7: 2, 8: 4, 9: 4, 10: 2, 11: 3,
                     12: 2, 13: 2, 14: 2, 15: 1}  # C_k -> published level


def test_published_level_partition_scitepress_2021() -> None:
    levels = level_partition(SCITEPRESS_FRM)
    level_of = {i + 1: k for k, level in enumerate(levels, start=1) for i in level}
    assert {c: level_of[c] for c in SCITEPRESS_LEVELS} == SCITEPRESS_LEVELS
    # Table 4 prints the sets of the iteration that places each cause (1-based):
    # C2: R = {2, 8, 9}, Q = {2, 3, 5, 8, 9, 16}; C6: R = {6}, Q = {2, 3, 5, 6, 8, 9, 16}.
    for cause, r_pub, q_pub in [(2, {2, 8, 9}, {2, 3, 5, 8, 9, 16}),
                                (6, {6}, {2, 3, 5, 6, 8, 9, 16})]:
        left = {i for i, k in level_of.items() if k >= level_of[cause]}
        i = cause - 1
        assert {j + 1 for j in reachable_set(SCITEPRESS_FRM, i)} & left == r_pub
        assert {j + 1 for j in antecedent_set(SCITEPRESS_FRM, i)} & left == q_pub
    # The printed matrix is not transitively closed (C2 -> C8 -> C3 but C2 -/-> C3), as the
    # published procedure applies the partition to it as printed; the closure differs.
    assert SCITEPRESS_FRM[1, 7] and SCITEPRESS_FRM[7, 2] and not SCITEPRESS_FRM[1, 2]
    assert not np.array_equal(reachability(SCITEPRESS_FRM), SCITEPRESS_FRM.astype(bool))


def test_level_partition_that_cannot_proceed_raises() -> None:
    # A 3-cycle without its closure: every R(i) holds an element outside Q(i).
    with pytest.raises(ValueError, match="not a reachability matrix"):
        level_partition([[1, 1, 0], [0, 1, 1], [1, 0, 1]])
    # Its closure is one mutually reachable set: a single level.
    assert level_partition(reachability([[0, 1, 0], [0, 0, 1], [1, 0, 0]])) == [[0, 1, 2]]


# --- cycles, isolated actions, skipped levels ---------------------------------------------


def test_cycle_shares_a_level_and_is_reported() -> None:
    # u -> r, u <-> v (mutually reachable), w -> v.
    tree = ProbabilisticTree.from_config(
        {"actions": ["r", "u", "v", "w"],
         "edges": [["u", "r"], ["u", "v"], ["v", "u"], ["w", "v"]]})
    assert tree.levels == (("r",), ("u", "v"), ("w",))
    assert tree.cycles == (("u", "v"),)
    assert tree.edges == (("r", "u"), ("r", "v"), ("u", "w"), ("v", "w"))
    assert tree.paths() == (("r", "u", "v", "w"),)  # the merged node contributes both
    assert tree.level_of("v") == tree.level_of("u") == 2


def test_all_in_one_cycle_is_one_root_and_leaf() -> None:
    tree = ProbabilisticTree.from_config(
        {"actions": ["a", "b", "c"], "edges": [["a", "b"], ["b", "c"], ["c", "a"]]})
    assert tree.levels == (("a", "b", "c"),)
    assert tree.cycles == (("a", "b", "c"),)
    assert tree.roots == tree.leaves == ("a", "b", "c")
    assert tree.paths() == (("a", "b", "c"),)


def test_isolated_action_is_its_own_path() -> None:
    names = [*BOLT_ACTIONS, "z"]
    b = np.zeros((7, 7), dtype=int)
    b[:6, :6] = BOLT_ADJACENCY
    tree = ProbabilisticTree.from_adjacency(names, b)
    assert tree.levels[0] == ("a_x", "a_y", "z")  # R(z) = Q(z) = {z}: level 1
    assert "z" in tree.roots and "z" in tree.leaves
    assert tree.paths() == (*TREE_PATHS, ("z",))


def test_link_that_skips_a_level_is_kept() -> None:
    # a -> b -> c and x -> b, x -> w: x is on level 3, w on level 1; x -> w is a direct
    # link (no chain implies it) across level 2.
    tree = ProbabilisticTree.from_config(
        {"actions": ["c", "b", "a", "x", "w"],
         "edges": [["b", "c"], ["a", "b"], ["x", "b"], ["x", "w"]]})
    assert tree.levels == (("c", "w"), ("b",), ("a", "x"))
    assert ("w", "x") in tree.edges
    assert tree.paths() == (("c", "b", "a"), ("c", "b", "x"), ("w", "x"))


def test_transitive_links_are_not_hierarchy_edges() -> None:
    # a -> b -> c plus the implied a -> c given explicitly: the skeleton drops a -> c.
    tree = ProbabilisticTree.from_config(
        {"actions": ["a", "b", "c"], "edges": [["a", "b"], ["b", "c"], ["a", "c"]]})
    assert tree.edges == (("b", "a"), ("c", "b"))
    assert tree.paths() == (("c", "b", "a"),)


# --- malformed input -----------------------------------------------------------------------


@pytest.mark.parametrize(("config", "message"), [
    ({"actions": ["a", "a"], "edges": []}, "duplicate name"),
    ({"actions": [], "edges": []}, "at least one action"),
    ({"actions": ["a", 3], "edges": []}, "non-empty strings"),
    ({"actions": "ab", "edges": []}, "list of names"),
    ({"edges": []}, "missing 'actions'"),
    ({"actions": ["a"]}, "exactly one of 'edges' or 'adjacency'"),
    ({"actions": ["a"], "edges": [], "adjacency": [[0]]}, "exactly one of"),
    ({"actions": ["a"], "edges": [], "weights": 1}, "unknown key"),
    ({"actions": ["a", "b"], "edges": [["a", "q"]]}, "unknown action 'q'"),
    ({"actions": ["a", "b"], "edges": [["a"]]}, r"edges\[0\]: expected a \[from, to\] pair"),
    ({"actions": ["a", "b"], "edges": "ab"}, "list of"),
    ({"actions": ["a", "b"], "adjacency": [[0, 1, 0], [0, 0, 0]]}, "square matrix"),
    ({"actions": ["a", "b", "c"], "adjacency": [[0, 1], [0, 0]]}, "does not match the 3"),
    ({"actions": ["a", "b"], "adjacency": [[0, 2], [0, 0]]}, r"0/1 entries, got 2 at \[0, 1\]"),
    ({"actions": ["a", "b"], "adjacency": [[0, 0.5], [0, 0]]}, "0/1 entries, got 0.5"),
    ({"actions": ["a", "b"], "adjacency": [["0", "1"], ["0", "0"]]}, "0/1 entries, got dtype"),
    ({"actions": ["a", "b"], "adjacency": [[0, 1], [0]]}, "not a rectangular matrix"),
])
def test_malformed_config_raises_clear_error(config: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ProbabilisticTree.from_config(config)


def test_non_mapping_config_and_unknown_level_query() -> None:
    with pytest.raises(ValueError, match="expected a mapping"):
        ProbabilisticTree.from_config([["a", "b"]])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown action 'q'"):
        bolt_tree().level_of("q")


def test_tree_matrices_are_read_only() -> None:
    tree = bolt_tree()
    with pytest.raises(ValueError):
        tree.reachability[0, 1] = True
