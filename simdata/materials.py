"""Material laws: the rubber thread (Fig. 6) and the thin McKibben muscle (Fig. 7, Eq. 10).

Both laws are read from measurement tables (CSV), so a user can drop in their own curves:

``rubber_thread.csv``
    Columns ``stretch,load_N,branch``: length over natural length, tensile load in N, and
    ``loading`` or ``unloading``.  Hysteresis is removed by averaging the two branches on a common
    stretch grid (the paper's simplification), then a polynomial in ``stretch - 1`` (no constant
    term, so the load is exactly zero at the natural length) is fitted by least squares, choosing
    the lowest order whose error-vector norm is below 1 % of the largest measured load (the paper's
    rule; it got order 9).  The law is tension-only: a slack thread (stretch <= 1) carries no load
    and stores no energy.  Beyond the measured range the load is extended linearly with the end
    slope, so a solver that overshoots sees a finite, monotone law.

``muscle.csv``
    Columns ``pressure_MPa,gmax_N,rmax``: the blocked force g_max(P) and the free contraction
    ratio r_max(P) of one muscle, interpolated linearly in pressure.  Eq. 10 gives the pull at route
    length l, g = (1 - (l0 - l) / (r_max l0)) g_max, which is zero at the fully contracted length
    l0 (1 - r_max); shorter than that the muscle is slack and pulls nothing (energy zero).

The default tables in ``simdata/data`` are synthetic (the paper does not publish its raw curves):
see ``simdata/data/README.md`` for where each number comes from and how they were calibrated.

Units: tables are in the units their column names say; everything returned is SI (N, m, J, Pa).
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np

from .params import MPA

DATA_DIR = Path(__file__).resolve().parent / "data"
RUBBER_FILE = "rubber_thread.csv"
MUSCLE_FILE = "muscle.csv"
FIT_TOLERANCE = 0.01  # error-vector norm below 1 % of the largest load (paper, Sec. II-B)
MAX_FIT_ORDER = 20


class MaterialError(ValueError):
    """A material table is missing, malformed, or physically meaningless."""


def _read_table(path: Path, columns: dict[str, type]) -> list[dict]:
    """Read a CSV with the given typed columns; raise MaterialError naming file and line."""
    if not path.is_file():
        raise MaterialError(f"{path}: file not found")
    rows = []
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        header = None
        for lineno, raw in enumerate(reader, start=1):
            if not raw or raw[0].lstrip().startswith("#"):
                continue
            cells = [c.strip() for c in raw]
            if header is None:
                header = cells
                missing = [c for c in columns if c not in header]
                if missing:
                    raise MaterialError(f"{path}:{lineno}: header lacks column(s) {', '.join(missing)}; "
                                        f"expected {','.join(columns)}")
                continue
            if len(cells) != len(header):
                raise MaterialError(f"{path}:{lineno}: expected {len(header)} fields, got {len(cells)}")
            row = {}
            for name, typ in columns.items():
                cell = cells[header.index(name)]
                try:
                    value = typ(cell)
                except ValueError:
                    raise MaterialError(f"{path}:{lineno}: column {name!r} is not a {typ.__name__}: {cell!r}") from None
                if typ is float and not math.isfinite(value):
                    raise MaterialError(f"{path}:{lineno}: column {name!r} is not finite: {cell!r}")
                row[name] = value
            row["_line"] = lineno
            rows.append(row)
    if header is None:
        raise MaterialError(f"{path}: empty file (no header)")
    if not rows:
        raise MaterialError(f"{path}: no data rows")
    return rows


def select_order(x: np.ndarray, y: np.ndarray, tolerance: float = FIT_TOLERANCE,
                 max_order: int = MAX_FIT_ORDER) -> tuple[int, np.ndarray]:
    """Lowest polynomial order meeting the paper's 1 % rule, and its coefficients.

    Fits ``y ~ sum_{k=1..n} c_k x^k`` (no constant term) by least squares for n = 1, 2, ...
    and returns the first n with ``||fit - y||_2 < tolerance * max|y|``.

    Parameters
    ----------
    x : (m,) float
        ``stretch - 1``.
    y : (m,) float
        Load, N.

    Returns
    -------
    order : int
    coef : (order,) float
        c_1..c_n for powers of ``x``.
    """
    scale = float(np.max(np.abs(x))) or 1.0
    u = x / scale  # fit in [0, 1] for conditioning, then undo the scaling
    limit = tolerance * float(np.max(np.abs(y)))
    for n in range(1, max_order + 1):
        V = np.stack([u**k for k in range(1, n + 1)], axis=1)
        c, *_ = np.linalg.lstsq(V, y, rcond=None)
        if np.linalg.norm(V @ c - y) < limit:
            return n, c / scale ** np.arange(1, n + 1)
    raise MaterialError(f"no polynomial up to order {max_order} fits the curve within {tolerance:.0%}")


@dataclasses.dataclass(frozen=True)
class RubberLaw:
    """Tension-only rubber-thread law f(l) with energy F(l) (Eq. 12), for one natural length.

    Attributes
    ----------
    coef : (n,) float
        Load in N as ``sum_k coef[k-1] * (stretch - 1)^k`` on the measured range.
    max_stretch : float
        Largest measured stretch; the law is extended linearly beyond it.
    natural_length : float
        l0, m.
    max_load : float
        Largest measured (hysteresis-averaged) load, N.
    source : str
        File the law came from.
    """

    coef: np.ndarray
    max_stretch: float
    natural_length: float
    max_load: float
    source: str = ""

    @property
    def order(self) -> int:
        """Order of the fitted polynomial."""
        return len(self.coef)

    def with_natural_length(self, natural_length: float) -> "RubberLaw":
        """The same material cut to another natural length (force depends on stretch only)."""
        return dataclasses.replace(self, natural_length=float(natural_length))

    def _poly(self, x, deriv: int = 0):
        """Polynomial (or its derivative) in x = stretch - 1, and its antiderivative for deriv=-1."""
        out = np.zeros_like(x, dtype=float)
        for k, c in enumerate(self.coef, start=1):
            if deriv == 0:
                out = out + c * x**k
            elif deriv == 1:
                out = out + k * c * x ** (k - 1)
            else:
                out = out + c * x ** (k + 1) / (k + 1)
        return out

    def load_of_stretch(self, stretch) -> np.ndarray:
        """Load in N at the given stretch ratio(s); zero for stretch <= 1."""
        s = np.asarray(stretch, dtype=float)
        xm = self.max_stretch - 1.0
        x = np.clip(s - 1.0, 0.0, xm)
        f = self._poly(x)
        beyond = np.maximum(s - self.max_stretch, 0.0)
        f = f + self._poly(np.asarray(xm), 1) * beyond
        return np.where(s > 1.0, np.maximum(f, 0.0), 0.0)

    def force(self, length) -> np.ndarray:
        """Thread tension f(l), N, at length(s) l in m (``(...)`` float in, same shape out)."""
        return self.load_of_stretch(np.asarray(length, dtype=float) / self.natural_length)

    def energy(self, length) -> np.ndarray:
        """Stored energy F(l) = integral of f from l0 to l, J; zero while slack."""
        s = np.asarray(length, dtype=float) / self.natural_length
        xm = self.max_stretch - 1.0
        x = np.clip(s - 1.0, 0.0, xm)
        e = self._poly(x, -1)
        beyond = np.maximum(s - self.max_stretch, 0.0)
        fm = float(self._poly(np.asarray(xm)))
        km = float(self._poly(np.asarray(xm), 1))
        e = e + fm * beyond + 0.5 * km * beyond**2
        return np.where(s > 1.0, e, 0.0) * self.natural_length

    def native_cubic(self, n: int = 400) -> tuple[np.ndarray, float]:
        """The law as MuJoCo's native tendon spring: a cubic in the extension, fitted on the table.

        MuJoCo's polynomial tendon stiffness (at most cubic) with a ``springlength="0 l0"``
        deadband gives f = k1 dx + k2 dx^2 + k3 dx^3 for dx = l - l0 > 0 and nothing while slack,
        all inside ``mj_step``.  The cubic is a least-squares fit of this law over the measured
        range (stretch 1 to ``max_stretch``); beyond it the two differ (cubic vs linear).

        Returns
        -------
        coef : (3,) float
            k1 (N/m), k2 (N/m^2), k3 (N/m^3).
        max_error : float
            Largest |cubic - law| on the measured range, as a fraction of ``max_load``.
        """
        s = np.linspace(1.0, self.max_stretch, n)
        dx = (s - 1.0) * self.natural_length
        f = self.load_of_stretch(s)
        A = np.stack([dx, dx**2, dx**3], axis=1)
        coef = np.linalg.lstsq(A, f, rcond=None)[0]
        return coef, float(np.max(np.abs(A @ coef - f)) / self.max_load)

    def stiffness(self, length) -> np.ndarray:
        """df/dl, N/m (zero while slack)."""
        s = np.asarray(length, dtype=float) / self.natural_length
        xm = self.max_stretch - 1.0
        x = np.clip(s - 1.0, 0.0, xm)
        k = np.where(s > self.max_stretch, self._poly(np.asarray(xm), 1), self._poly(x, 1))
        return np.where(s > 1.0, k, 0.0) / self.natural_length


def _average_branches(path: Path, rows: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Average the loading and unloading branches on the loading grid (hysteresis removed)."""
    branches = {}
    for r in rows:
        b = r["branch"].lower()
        if b not in ("loading", "unloading"):
            raise MaterialError(f"{path}:{r['_line']}: branch must be 'loading' or 'unloading', got {r['branch']!r}")
        if r["stretch"] <= 0:
            raise MaterialError(f"{path}:{r['_line']}: stretch must be positive, got {r['stretch']}")
        branches.setdefault(b, []).append((r["stretch"], r["load_N"]))
    curves = {}
    for b, pts in branches.items():
        pts.sort()
        s = np.array([p[0] for p in pts])
        if np.any(np.diff(s) <= 0):
            raise MaterialError(f"{path}: branch {b!r} repeats a stretch value")
        curves[b] = (s, np.array([p[1] for p in pts]))
    if "loading" not in curves:
        raise MaterialError(f"{path}: no 'loading' rows")
    s, f = curves["loading"]
    if "unloading" in curves:
        su, fu = curves["unloading"]
        keep = (s >= su[0]) & (s <= su[-1])
        s, f = s[keep], 0.5 * (f[keep] + np.interp(s[keep], su, fu))
    keep = s >= 1.0  # below the natural length the thread is slack by definition
    s, f = s[keep], f[keep]
    if len(s) < 3:
        raise MaterialError(f"{path}: fewer than 3 points with stretch >= 1")
    if np.max(f) <= 0:
        raise MaterialError(f"{path}: no positive load")
    return s, f


def load_rubber(path: Path | str | None = None, natural_length: float = 0.05) -> RubberLaw:
    """Read a rubber-thread table and fit the paper's polynomial law.

    Parameters
    ----------
    path : path-like, optional
        CSV file, or a directory holding ``rubber_thread.csv``; the shipped default if None.
    natural_length : float
        l0 of the thread, m.
    """
    path = _resolve(path, RUBBER_FILE)
    rows = _read_table(path, {"stretch": float, "load_N": float, "branch": str})
    s, f = _average_branches(path, rows)
    order, coef = select_order(s - 1.0, f)
    law = RubberLaw(coef=coef, max_stretch=float(s[-1]), natural_length=float(natural_length),
                    max_load=float(np.max(f)), source=str(path))
    grid = np.linspace(1.0, s[-1], 400)
    if np.any(law._poly(grid - 1.0) < -FIT_TOLERANCE * law.max_load):
        raise MaterialError(f"{path}: fitted load goes negative inside the measured range; check the data")
    return law


@dataclasses.dataclass(frozen=True)
class MuscleLaw:
    """Thin McKibben muscle per Eq. 10, with g_max(P) and r_max(P) from a table.

    Attributes
    ----------
    pressure : (m,) float
        Table pressures, Pa (increasing).
    gmax : (m,) float
        Blocked force at each pressure, N.
    rmax : (m,) float
        Free contraction ratio at each pressure (0-1).
    """

    pressure: np.ndarray
    gmax: np.ndarray
    rmax: np.ndarray
    source: str = ""

    def params(self, pressure):
        """(g_max, r_max) at pressure(s) in Pa, linear in the table; error outside it.

        Scalars in give floats out; an array of pressures gives two arrays of its shape.
        """
        p = np.asarray(pressure, dtype=float)
        if np.any(p < self.pressure[0] - 1e-9) or np.any(p > self.pressure[-1] + 1e-9):
            bad = float(p.flat[np.argmax(np.abs(p - np.clip(p, self.pressure[0], self.pressure[-1])))])
            raise ValueError(f"pressure {bad / MPA:.3f} MPa outside the muscle table "
                             f"({self.pressure[0] / MPA:.2f}-{self.pressure[-1] / MPA:.2f} MPa)")
        g, r = np.interp(p, self.pressure, self.gmax), np.interp(p, self.pressure, self.rmax)
        return (float(g), float(r)) if p.ndim == 0 else (g, r)

    def force(self, length, rest_length: float, pressure) -> np.ndarray:
        """Pull g(l) of Eq. 10, N, for route length(s) l (m) and unpressurised length l0 (m).

        ``pressure`` (Pa) is a scalar or broadcasts against ``length`` (one pressure per muscle).
        """
        gmax, rmax = self.params(pressure)
        l = np.asarray(length, dtype=float)
        rsafe = np.maximum(rmax, 1e-9)
        g = (1.0 - (rest_length - l) / (rsafe * rest_length)) * gmax
        return np.where((np.asarray(gmax) > 0) & (np.asarray(rmax) > 0), np.maximum(g, 0.0), 0.0)

    def energy(self, length, rest_length: float, pressure: float) -> np.ndarray:
        """G(l) = integral of g from the fully contracted length, J (zero while slack)."""
        gmax, rmax = self.params(pressure)
        l = np.asarray(length, dtype=float)
        if gmax <= 0 or rmax <= 0:
            return np.zeros_like(l)
        l_free = rest_length * (1.0 - rmax)
        k = gmax / (rmax * rest_length)
        return 0.5 * k * np.maximum(l - l_free, 0.0) ** 2

    def stiffness(self, length, rest_length: float, pressure: float) -> np.ndarray:
        """dg/dl, N/m (zero while slack)."""
        gmax, rmax = self.params(pressure)
        l = np.asarray(length, dtype=float)
        if gmax <= 0 or rmax <= 0:
            return np.zeros_like(l)
        return np.where(l > rest_length * (1.0 - rmax), gmax / (rmax * rest_length), 0.0)


def load_muscle(path: Path | str | None = None) -> MuscleLaw:
    """Read a muscle table (``pressure_MPa,gmax_N,rmax``); a directory means its ``muscle.csv``."""
    path = _resolve(path, MUSCLE_FILE)
    rows = _read_table(path, {"pressure_MPa": float, "gmax_N": float, "rmax": float})
    rows.sort(key=lambda r: r["pressure_MPa"])
    p = np.array([r["pressure_MPa"] for r in rows]) * MPA
    for r in rows:
        if r["pressure_MPa"] < 0 or r["gmax_N"] < 0:
            raise MaterialError(f"{path}:{r['_line']}: pressure and gmax must be non-negative")
        if not 0.0 <= r["rmax"] < 1.0:
            raise MaterialError(f"{path}:{r['_line']}: rmax must be in [0, 1), got {r['rmax']}")
    if np.any(np.diff(p) <= 0):
        raise MaterialError(f"{path}: pressures must be distinct")
    if len(p) < 2:
        raise MaterialError(f"{path}: need at least two pressures")
    return MuscleLaw(pressure=p, gmax=np.array([r["gmax_N"] for r in rows]),
                     rmax=np.array([r["rmax"] for r in rows]), source=str(path))


def _resolve(path, default_name: str) -> Path:
    if path is None:
        return DATA_DIR / default_name
    path = Path(path)
    return path / default_name if path.is_dir() else path


@dataclasses.dataclass(frozen=True)
class Materials:
    """The rubber and muscle laws used together by the static model and the simulator."""

    rubber: RubberLaw
    muscle: MuscleLaw


def load_materials(directory: Path | str | None = None, natural_length: float = 0.05) -> Materials:
    """Both laws from a directory holding ``rubber_thread.csv`` and ``muscle.csv`` (default: shipped)."""
    if directory is not None and not Path(directory).is_dir():
        raise MaterialError(f"{directory}: materials directory not found")
    return Materials(rubber=load_rubber(directory, natural_length), muscle=load_muscle(directory))
