"""Hierarchical tree of an action space by Interpretive Structural Modelling (ISM).

Paper section 4.1.1: from an adjacency matrix ``B`` over the primitive actions, the
reachability matrix ``C = (B + I)^k`` (Boolean powers until it stops changing) is
partitioned into levels; the root-to-leaf paths of the resulting tree are the reduced
action set ``F`` (4.1.2).

Convention (the paper's): ``B[i, j] = 1`` means action ``i`` leads to action ``j`` in the
ISM sense, so ``j`` ends up on a level *above* ``i``. The first level found (elements with
``R(i) ∩ Q(i) = R(i)``) holds the roots, the next level their children, and so on. For the
bolt, ``B[M_y, a_x] = 1``: the bolt rotation ``M_y`` is produced through the shaft move
``a_x``, which makes ``a_x`` a root with child ``M_y`` (paper result (17)).

Everything here is generic numpy; nothing depends on the twin.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

BoolMatrix = np.ndarray  # bool [n, n]


def _square_01(matrix: Any, what: str) -> BoolMatrix:
    """``matrix`` as a bool [n, n] array; ValueError unless square with 0/1 entries."""
    try:
        arr = np.asarray(matrix)
    except ValueError as exc:  # ragged nested lists
        raise ValueError(f"{what}: not a rectangular matrix (rows of unequal length?)") from exc
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
        raise ValueError(f"{what}: expected a square matrix, got shape {arr.shape}")
    if arr.dtype != bool:
        if arr.dtype.kind not in "iuf":
            raise ValueError(f"{what}: expected 0/1 entries, got dtype {arr.dtype}")
        bad = ~np.isin(arr, (0, 1))
        if bad.any():
            i, j = (int(v) for v in np.argwhere(bad)[0])
            raise ValueError(
                f"{what}: expected 0/1 entries, got {arr[i, j].item()!r} at [{i}, {j}]")
    return arr.astype(bool)


def reachability(adjacency: Any) -> BoolMatrix:
    """Reachability matrix ``C = (B + I)^k`` of an adjacency matrix ``B`` (bool [n, n]).

    Boolean powers of ``B + I`` grow monotonically and stop changing once ``k`` reaches
    the longest path length (at most ``n - 1``); squaring reaches that fixed point in
    ``log2(n)`` products. ``C[i, j]`` is True when ``j`` can be reached from ``i`` (every
    element reaches itself).
    """
    b = _square_01(adjacency, "adjacency")
    c = b | np.eye(len(b), dtype=bool)
    while True:
        # Boolean product: (C C)[i, j] = OR_k C[i, k] AND C[k, j], via a path count > 0.
        nxt = (c.astype(np.int64) @ c.astype(np.int64)) > 0
        if np.array_equal(nxt, c):
            return c
        c = nxt


def reachable_set(c: BoolMatrix, i: int) -> frozenset[int]:
    """``R(i)``: the columns with a 1 in row ``i`` of ``C`` (bool [n, n])."""
    return frozenset(int(j) for j in np.flatnonzero(c[i]))


def antecedent_set(c: BoolMatrix, i: int) -> frozenset[int]:
    """``Q(i)``: the rows with a 1 in column ``i`` of ``C`` (bool [n, n])."""
    return frozenset(int(j) for j in np.flatnonzero(c[:, i]))


def level_partition(c: Any) -> list[list[int]]:
    """ISM levels of a reachability matrix ``C`` (bool [n, n]), first (root) level first.

    Element ``i`` is on the current level when ``R(i) ∩ Q(i) = R(i)`` with both sets taken
    over the elements not yet placed; the level is removed and the test repeated. Indices
    within a level are ascending. On a reachability matrix (reflexive and transitive, as
    returned by :func:`reachability`) this always terminates; on another matrix it may
    find no element for a level, which raises ``ValueError``.
    """
    c = _square_01(c, "reachability matrix")
    remaining = set(range(len(c)))
    levels: list[list[int]] = []
    while remaining:
        level = [i for i in sorted(remaining)
                 if reachable_set(c, i) & remaining <= antecedent_set(c, i)]
        if not level:
            raise ValueError(
                f"level partition stuck after {len(levels)} level(s): no element among "
                f"{sorted(remaining)} has R(i) ∩ Q(i) = R(i); the matrix is not a reachability "
                "matrix (pass reachability(B), the transitive closure of B + I)")
        levels.append(level)
        remaining -= set(level)
    return levels


def _classes(c: BoolMatrix) -> list[tuple[int, ...]]:
    """Mutual-reachability classes of ``C`` (strongly connected sets), by first index."""
    mutual = c & c.T
    seen: set[int] = set()
    out = []
    for i in range(len(c)):
        if i not in seen:
            members = tuple(int(j) for j in np.flatnonzero(mutual[i]))
            seen.update(members)
            out.append(members)
    return out


def skeleton(c: Any) -> BoolMatrix:
    """Reduced matrix (bool [n, n]) of a reachability matrix: the links no chain implies.

    ``S[i, j]`` is True when ``i``'s class reaches ``j``'s class directly, i.e. through no
    third class (transitive reduction of the class graph, the ISM digraph's minimum-edge
    form). Links inside a cycle class are not hierarchy links and stay False.
    """
    c = reachability(c)  # idempotent on a reachability matrix; makes any B safe
    classes = _classes(c)
    cls_of = np.empty(len(c), dtype=np.int64)
    for k, members in enumerate(classes):
        cls_of[list(members)] = k
    # Class graph D[a, b]: a reaches b, a != b (a DAG: mutual reachers share a class).
    d = np.zeros((len(classes), len(classes)), dtype=bool)
    for a, members in enumerate(classes):
        d[a, cls_of[np.flatnonzero(c[members[0]])]] = True
        d[a, a] = False
    direct = d & ~((d.astype(np.int64) @ d.astype(np.int64)) > 0)
    return direct[cls_of][:, cls_of]


def _names(names: Sequence[str], indices: Sequence[int]) -> tuple[str, ...]:
    return tuple(names[i] for i in indices)


@dataclass(frozen=True, eq=False)
class ProbabilisticTree:
    """ISM hierarchy of an action set and its root-to-leaf paths (the reduced action set).

    * ``levels``: level 1 (the roots) first, names in declaration order.
    * ``edges``: hierarchy links ``(parent, child)`` from the skeleton matrix. In a graded
      hierarchy (the bolt's) they join consecutive levels; a direct link that skips a level
      (no chain implies it) is kept, since dropping it would cut its child off that parent.
    * ``cycles``: actions that reach each other (a strongly connected set) have identical
      reachable and antecedent sets, so ISM puts them on one level as a single node. Each
      merged set with more than one action is listed here; in :meth:`paths` a merged node
      contributes all its actions, consecutively, in declaration order.
    * An action with no links at all is a root and a leaf at once: a one-action path.
    """

    actions: tuple[str, ...]
    adjacency: BoolMatrix
    """``B`` (bool [n, n], read-only)."""
    reachability: BoolMatrix
    """``C = (B + I)^k`` (bool [n, n], read-only)."""
    skeleton: BoolMatrix
    """Reduced matrix (bool [n, n], read-only), in ``B``'s direction: child -> parent."""
    levels: tuple[tuple[str, ...], ...]
    edges: tuple[tuple[str, str], ...]
    cycles: tuple[tuple[str, ...], ...]
    roots: tuple[str, ...]
    leaves: tuple[str, ...]

    @classmethod
    def from_adjacency(cls, names: Sequence[str], adjacency: Any) -> ProbabilisticTree:
        """Tree of actions ``names`` (n) with adjacency matrix ``B`` (0/1 [n, n])."""
        names = _check_names(names)
        b = _square_01(adjacency, "adjacency")
        if len(b) != len(names):
            raise ValueError(f"adjacency: shape {b.shape} does not match the {len(names)} "
                             f"actions {list(names)}")
        c = reachability(b)
        s = skeleton(c)
        n = len(names)
        edges = tuple((names[j], names[i]) for j in range(n) for i in range(n) if s[i, j])
        cycles = tuple(_names(names, m) for m in _classes(c) if len(m) > 1)
        for m in (b, c, s):
            m.flags.writeable = False
        return cls(
            actions=names, adjacency=b, reachability=c, skeleton=s,
            levels=tuple(_names(names, lv) for lv in level_partition(c)),
            edges=edges, cycles=cycles,
            roots=_names(names, [i for i in range(n) if not s[i].any()]),
            leaves=_names(names, [i for i in range(n) if not s[:, i].any()]),
        )

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> ProbabilisticTree:
        """Tree from ``{"actions": [...], "edges": [[i, j], ...]}`` or ``{"actions": [...],
        "adjacency": [[0, 1, ...], ...]}``.

        An edge ``[i, j]`` sets ``B[i, j] = 1``: ``i`` leads to ``j``, so ``j`` sits on a
        level above ``i`` (for the bolt: ``["M_y", "a_x"]``).
        """
        if not isinstance(config, Mapping):
            raise ValueError(f"tree config: expected a mapping, got {type(config).__name__}")
        unknown = set(config) - {"actions", "edges", "adjacency"}
        if unknown:
            raise ValueError(f"tree config: unknown key(s) {sorted(unknown)}; expected "
                             "'actions' and one of 'edges' or 'adjacency'")
        if "actions" not in config:
            raise ValueError("tree config: missing 'actions' (the list of action names)")
        names = _check_names(config["actions"])
        if ("edges" in config) == ("adjacency" in config):
            raise ValueError("tree config: expected exactly one of 'edges' or 'adjacency'")
        if "adjacency" in config:
            return cls.from_adjacency(names, config["adjacency"])
        return cls.from_adjacency(names, _edges_matrix(names, config["edges"]))

    def paths(self) -> tuple[tuple[str, ...], ...]:
        """Root-to-leaf paths as tuples of action names (the reduced action set ``F``).

        Depth first from each root; roots and children in declaration order.
        """
        index = {a: i for i, a in enumerate(self.actions)}
        classes = _classes(self.reachability)
        cls_of = {i: k for k, m in enumerate(classes) for i in m}
        children: dict[int, list[int]] = {k: [] for k in range(len(classes))}
        for parent, child in self.edges:
            p, ch = cls_of[index[parent]], cls_of[index[child]]
            if ch not in children[p]:
                children[p].append(ch)
        out: list[tuple[str, ...]] = []

        def walk(k: int, prefix: tuple[str, ...]) -> None:
            here = prefix + _names(self.actions, classes[k])
            if not children[k]:
                out.append(here)
            for ch in sorted(children[k], key=lambda c: classes[c][0]):
                walk(ch, here)

        root_classes = sorted({cls_of[index[r]] for r in self.roots},
                              key=lambda k: classes[k][0])
        for k in root_classes:
            walk(k, ())
        return tuple(out)

    def actions_per_root(self) -> tuple[tuple[str, ...], ...]:
        """Joint actions taking one root-to-leaf path under *each* root at once (the x-y
        stage moves both axes in one step): the leaves, in root order; the product of the
        roots' path sets, first root slowest. For the bolt: ``twin.actions.TREE_ACTIONS``."""
        by_root: dict[str, list[str]] = {}
        for path in self.paths():
            by_root.setdefault(path[0], []).append(path[-1])
        combos: list[tuple[str, ...]] = [()]
        for root in dict.fromkeys(p[0] for p in self.paths()):
            combos = [(*c, leaf) for c in combos for leaf in by_root[root]]
        return tuple(combos)

    def level_of(self, action: str) -> int:
        """Level (1 = roots) of ``action``."""
        for k, level in enumerate(self.levels, start=1):
            if action in level:
                return k
        raise ValueError(f"unknown action {action!r}; expected one of {list(self.actions)}")


def _check_names(names: Any) -> tuple[str, ...]:
    if isinstance(names, str) or not isinstance(names, Sequence):
        raise ValueError(f"actions: expected a list of names, got {names!r}")
    out = tuple(names)
    if not out:
        raise ValueError("actions: expected at least one action name")
    for a in out:
        if not isinstance(a, str) or not a:
            raise ValueError(f"actions: expected non-empty strings, got {a!r}")
    dupes = sorted({a for a in out if out.count(a) > 1})
    if dupes:
        raise ValueError(f"actions: duplicate name(s) {dupes}")
    return out


def _edges_matrix(names: tuple[str, ...], edges: Any) -> BoolMatrix:
    """``B`` (bool [n, n]) from ``[[i, j], ...]`` name pairs."""
    if isinstance(edges, str) or not isinstance(edges, Sequence):
        raise ValueError(f"edges: expected a list of [from, to] pairs, got {edges!r}")
    index = {a: i for i, a in enumerate(names)}
    b = np.zeros((len(names), len(names)), dtype=bool)
    for k, edge in enumerate(edges):
        if isinstance(edge, str) or not isinstance(edge, Sequence) or len(edge) != 2:
            raise ValueError(f"edges[{k}]: expected a [from, to] pair, got {edge!r}")
        for name in edge:
            if name not in index:
                raise ValueError(f"edges[{k}]: unknown action {name!r}; expected one of "
                                 f"{list(names)}")
        b[index[edge[0]], index[edge[1]]] = True
    return b


#: Primitive actions of the bolt station (paper section 5): shaft moves, bolt rotations,
#: bolt translations.
BOLT_ACTIONS: tuple[str, ...] = ("a_x", "a_y", "M_x", "M_y", "T_x", "T_y")
#: ``B`` links of the bolt: each bolt motion is produced through one shaft move (a shaft
#: move in x pushes the head in x: it rotates the bolt about y or translates it in x).
BOLT_EDGES: tuple[tuple[str, str], ...] = (("M_y", "a_x"), ("T_x", "a_x"),
                                           ("M_x", "a_y"), ("T_y", "a_y"))
BOLT_ADJACENCY: BoolMatrix = _edges_matrix(BOLT_ACTIONS, BOLT_EDGES)
BOLT_ADJACENCY.flags.writeable = False


def bolt_tree() -> ProbabilisticTree:
    """The bolt's tree, paper (17): ``F = {a_x -> {M_y, T_x}; a_y -> {M_x, T_y}}``."""
    return ProbabilisticTree.from_adjacency(BOLT_ACTIONS, BOLT_ADJACENCY)
