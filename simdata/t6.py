"""T6 tensegrity topology and the paper's symmetric reduced coordinates (Eqs. 1-9).

This module is the single definition of the unit's nodes, struts, threads, triangles and muscle
routes; the static model, the MuJoCo builder, recognition and mapping all index nodes and threads
through it.

Naming follows Fig. 5 of the paper: node ``X_i^j`` (letter X in A, B, C; subscript i; superscript
j) is written ``"A1^2"`` for A_1^2.  Strut ``X_i`` joins ``X_i^1`` and ``X_i^2``.  Node order
(index 0-11) is A1^1, A1^2, B1^1, B1^2, C1^1, C1^2, A2^1, A2^2, B2^1, B2^2, C2^1, C2^2.

The 24 threads fall into the four symmetry classes of Eq. 9, six threads each (i = 1, 2 and
(X, Y) running cyclically over (A, B), (B, C), (C, A)):

1. ``X_i^i  Y_i^i``      the two end triangles (A1^1 B1^1 C1^1 at the bottom, A2^2 B2^2 C2^2 on top)
2. ``X_i^{3-i} Y_i^i``   e.g. A1^2 B1^1 (the paper's own example)
3. ``X_i^i  Y_{3-i}^i``  e.g. A1^1 B2^1
4. ``X_{3-i}^i Y_i^{3-i}``  e.g. B2^1 A1^2

The cyclic orientation of classes 2 and 3 is fixed by the paper: A1^2 B1^1 is a thread (class 2)
and the Pattern 2 triangle A1^1 A1^2 B2^1 is closed by threads A1^1 B2^1 and A1^2 B2^1.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

LETTERS = ("A", "B", "C")
_CYCLIC = (("A", "B"), ("B", "C"), ("C", "A"))


def node_name(letter: str, sub: int, sup: int) -> str:
    """Return the name of node X_sub^sup, e.g. ``node_name("A", 1, 2) == "A1^2"``."""
    return f"{letter}{sub}^{sup}"


NODE_NAMES: tuple[str, ...] = tuple(
    node_name(x, i, j) for i in (1, 2) for x in LETTERS for j in (1, 2)
)
"""The 12 node names in index order."""
NODE_INDEX: dict[str, int] = {n: k for k, n in enumerate(NODE_NAMES)}
N_NODES = 12
N_STRUTS = 6
N_THREADS = 24


def _idx(letter: str, sub: int, sup: int) -> int:
    return NODE_INDEX[node_name(letter, sub, sup)]


WAIST_NAMES: tuple[str, ...] = ("A1^2", "B1^2", "C1^2", "A2^1", "B2^1", "C2^1")
"""The six waist nodes: farthest from the unit's axis, the ones that touch the wall when gripping."""
WAIST: tuple[int, ...] = tuple(NODE_INDEX[n] for n in WAIST_NAMES)
TOP: tuple[int, ...] = tuple(NODE_INDEX[f"{x}2^2"] for x in LETTERS)
"""Indices of the top triangle (shared with the next unit's bottom triangle)."""
BOTTOM: tuple[int, ...] = tuple(NODE_INDEX[f"{x}1^1"] for x in LETTERS)
"""Indices of the bottom triangle."""
IMU_STRUT = "A1"
"""The strut that carries each unit's IMU, at its midpoint (``docs/robot.md``, "Per-unit IMU")."""


STRUTS: np.ndarray = np.array(
    [[_idx(x, i, 1), _idx(x, i, 2)] for i in (1, 2) for x in LETTERS], dtype=np.int64
)
"""(6, 2) int: node indices of each strut X_i^1 - X_i^2, in order A1, B1, C1, A2, B2, C2."""
STRUT_NAMES: tuple[str, ...] = tuple(f"{x}{i}" for i in (1, 2) for x in LETTERS)


def _thread_list() -> tuple[np.ndarray, np.ndarray]:
    pairs, classes = [], []
    for cls in (1, 2, 3, 4):
        for i in (1, 2):
            for x, y in _CYCLIC:
                if cls == 1:
                    a, b = (x, i, i), (y, i, i)
                elif cls == 2:
                    a, b = (x, i, 3 - i), (y, i, i)
                elif cls == 3:
                    a, b = (x, i, i), (y, 3 - i, i)
                else:  # class 4 holds both orientations: i = 1 gives X2^1 Y1^2, i = 2 gives Y2^1 X1^2
                    a, b = ((x, 3 - i, i), (y, i, 3 - i)) if i == 1 else ((y, i, 3 - i), (x, 3 - i, i))
                pairs.append([_idx(*a), _idx(*b)])
                classes.append(cls)
    return np.array(pairs, dtype=np.int64), np.array(classes, dtype=np.int64)


THREADS, THREAD_CLASS = _thread_list()
"""THREADS: (24, 2) int node indices; THREAD_CLASS: (24,) int symmetry class 1-4 of Eq. 9."""
THREAD_NAMES: tuple[str, ...] = tuple(f"{NODE_NAMES[a]}-{NODE_NAMES[b]}" for a, b in THREADS)


@dataclasses.dataclass(frozen=True)
class Triangle:
    """A point-strut triangle: vertex node ``x`` and the strut whose ends are ``y`` and ``z``.

    The two sides ``x-y`` and ``x-z`` are threads; 4/3 winding runs a muscle Y -> Z -> X -> Y -> Z.
    """

    x: int
    y: int
    z: int
    strut: int
    threads: tuple[int, int]  # thread indices of sides (x, y) and (x, z)

    @property
    def route(self) -> tuple[int, int, int, int, int]:
        """Node indices of the 4/3 muscle route Y -> Z -> X -> Y -> Z."""
        return (self.y, self.z, self.x, self.y, self.z)


def thread_index(a: int, b: int) -> int:
    """Index of the thread joining nodes ``a`` and ``b`` (either order); KeyError if none."""
    for k, (p, q) in enumerate(THREADS):
        if {int(p), int(q)} == {a, b}:
            return k
    raise KeyError(f"no thread between {NODE_NAMES[a]} and {NODE_NAMES[b]}")


def _triangles() -> tuple[Triangle, ...]:
    out = []
    adjacency = {n: set() for n in range(N_NODES)}
    for a, b in THREADS:
        adjacency[int(a)].add(int(b))
        adjacency[int(b)].add(int(a))
    for s, (y, z) in enumerate(STRUTS):
        for x in range(N_NODES):
            if x in (y, z):
                continue
            if int(y) in adjacency[x] and int(z) in adjacency[x]:
                out.append(Triangle(x, int(y), int(z), s, (thread_index(x, int(y)), thread_index(x, int(z)))))
    return tuple(out)


TRIANGLES: tuple[Triangle, ...] = _triangles()
"""The 12 point-strut triangles of the T6 (each node is the vertex of exactly one)."""


def _pattern(seed: tuple[str, str, str]) -> tuple[Triangle, ...]:
    """The triangle with vertex/strut of ``seed`` and its 5 images under the unit's symmetry."""
    (x0, y0, z0) = (NODE_INDEX[n] for n in seed)
    classes = tuple(sorted(int(THREAD_CLASS[t]) for t in _triangle_by_nodes(x0, y0, z0).threads))
    # Every triangle whose two threads fall in the same pair of classes is a symmetric image.
    return tuple(t for t in TRIANGLES if tuple(sorted(int(THREAD_CLASS[k]) for k in t.threads)) == classes)


def _triangle_by_nodes(x: int, y: int, z: int) -> Triangle:
    for t in TRIANGLES:
        if t.x == x and {t.y, t.z} == {y, z}:
            return t
    raise KeyError("no such triangle")


PATTERNS: dict[int, tuple[Triangle, ...]] = {
    1: _pattern(("B1^1", "A1^1", "A1^2")),  # triangle A1^1 A1^2 B1^1: threads of classes 1 and 2
    2: _pattern(("B2^1", "A1^1", "A1^2")),  # triangle A1^1 A1^2 B2^1: threads of classes 3 and 4
}
"""Muscle routes per pattern: 6 triangles each (Pattern 1 contracts axially, Pattern 2 extends)."""


def _rz(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def nodes_from_reduced(q, strut_length: float) -> np.ndarray:
    """Node positions from the reduced coordinates (Eqs. 1-8).

    Parameters
    ----------
    q : (4,) float or complex
        ``(r, theta, phi, h)``: side of the bottom triangle (m), polar and azimuthal angle of
        strut A1 (rad), distance between the bottom and top triangles (m).  Complex input is
        passed through (used for complex-step derivatives).
    strut_length : float
        L, m.

    Returns
    -------
    (12, 3) float (or complex)
        Node positions in the paper's frame (A1^1 at the origin, z the unit's axis), NODE_NAMES order.
    """
    r, th, ph, h = q
    dtype = np.result_type(np.asarray(q).dtype, float)
    X = np.zeros((N_NODES, 3), dtype=dtype)
    s3 = np.sqrt(3.0)
    a11 = np.array([0.0 * r, 0.0 * r, 0.0 * r])
    b11 = np.array([r, 0.0 * r, 0.0 * r])
    c11 = np.array([0.5 * r, 0.5 * s3 * r, 0.0 * r])
    a12 = strut_length * np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    p = np.array([0.5 * r, s3 / 6.0 * r, 0.5 * h])
    b12 = _rz(2.0 * np.pi / 3.0) @ (a12 - p) + p
    c12 = _rz(4.0 * np.pi / 3.0) @ (a12 - p) + p
    first = {"A": (a11, a12), "B": (b11, b12), "C": (c11, c12)}
    for x in LETTERS:
        for j in (1, 2):
            X[_idx(x, 1, j)] = first[x][j - 1]
            X[_idx(x, 2, j)] = 2.0 * p - first[x][2 - j]  # Eq. 8: X_2^j = 2P - X_1^{3-j}
    return X


def reduced_jacobian(q, strut_length: float) -> np.ndarray:
    """d(node positions)/dq by complex step (exact to rounding).

    Returns
    -------
    (12, 3, 4) float
    """
    q = np.asarray(q, dtype=float)
    J = np.empty((N_NODES, 3, 4))
    step = 1e-30
    for k in range(4):
        dq = q.astype(complex)
        dq[k] += 1j * step
        J[:, :, k] = nodes_from_reduced(dq, strut_length).imag / step
    return J


def thread_lengths(X: np.ndarray) -> np.ndarray:
    """Lengths of the 24 threads.

    Parameters
    ----------
    X : (..., 12, 3) float
        Node positions.

    Returns
    -------
    (..., 24) float
    """
    X = np.asarray(X)
    return np.linalg.norm(X[..., THREADS[:, 0], :] - X[..., THREADS[:, 1], :], axis=-1)


def strut_lengths(X: np.ndarray) -> np.ndarray:
    """Lengths of the 6 struts, ``(..., 6)`` from ``(..., 12, 3)`` node positions."""
    X = np.asarray(X)
    return np.linalg.norm(X[..., STRUTS[:, 0], :] - X[..., STRUTS[:, 1], :], axis=-1)


def muscle_route_lengths(X: np.ndarray, pattern: int) -> np.ndarray:
    """Route length of each of the pattern's 6 muscles: 2L plus its triangle's two threads.

    Parameters
    ----------
    X : (..., 12, 3) float
    pattern : {1, 2}

    Returns
    -------
    (..., 6) float
    """
    X = np.asarray(X)
    out = []
    for t in PATTERNS[pattern]:
        seg = [np.linalg.norm(X[..., a, :] - X[..., b, :], axis=-1) for a, b in itertools.pairwise(t.route)]
        out.append(sum(seg))
    return np.stack(out, axis=-1)


def segment_distance(p0, p1, q0, q1) -> float:
    """Minimum distance between segments p0-p1 and q0-q1 (3-D, real)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    c, b = d1 @ r, d1 @ d2
    denom = a * e - b * b
    s = np.clip((b * f - c * e) / denom, 0.0, 1.0) if denom > 1e-18 else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        t, s = 0.0, np.clip(-c / a, 0.0, 1.0)
    elif t > 1.0:
        t, s = 1.0, np.clip((b - c) / a, 0.0, 1.0)
    return float(np.linalg.norm(p0 + s * d1 - (q0 + t * d2)))


def min_strut_distance(X: np.ndarray) -> float:
    """Smallest axis-to-axis distance between any two of the 6 struts, m."""
    return min(
        segment_distance(X[STRUTS[i, 0]], X[STRUTS[i, 1]], X[STRUTS[j, 0]], X[STRUTS[j, 1]])
        for i, j in itertools.combinations(range(N_STRUTS), 2)
    )


def rest_reduced(strut_length: float) -> np.ndarray:
    """Reduced coordinates of the regular T6 (all 24 threads L*sqrt(6)/4; Jessen's icosahedron).

    Closed form: r = L*sqrt(6)/4, theta = arccos(1/sqrt(3)), phi = 0, h = L*sqrt(3)/2.

    Returns
    -------
    (4,) float
    """
    return np.array([strut_length * np.sqrt(6.0) / 4.0, np.arccos(1.0 / np.sqrt(3.0)), 0.0,
                     strut_length * np.sqrt(3.0) / 2.0])


def muscle_rest_length(strut_length: float, slack_factor: float) -> float:
    """Unpressurised muscle length: ``slack_factor`` x the encircled route length of the regular T6, m.

    The route (2L plus two rest threads) is the same for both patterns.
    """
    X0 = nodes_from_reduced(rest_reduced(strut_length), strut_length)
    return slack_factor * float(muscle_route_lengths(X0, 1)[0])
