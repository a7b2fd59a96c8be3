"""Figures of the static study (Figs. 8, 9, 11, 12 of the paper), drawn with matplotlib (Agg)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import t6  # noqa: E402
from .io import save_figure  # noqa: E402
from .params import MM, MPA  # noqa: E402

_STYLE = {("frictionless", 1): ("tab:green", "--"), ("calibrated", 1): ("tab:green", "-"),
          ("frictionless", 2): ("tab:purple", "--"), ("calibrated", 2): ("tab:purple", "-")}


def _ratio_figure(doc: dict, key: str, xkey: str, xlabel: str, path: Path, measured_x: float) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    rows = doc[key]
    for ax, quantity, label in ((axes[0], "axial_ratio", "(a) axial"), (axes[1], "radial_ratio", "(b) radial")):
        for (model, pattern), (color, ls) in _STYLE.items():
            sel = [r for r in rows if r["model"] == model and r["pattern"] == pattern]
            if not sel:
                continue
            x = np.array([r[xkey] for r in sel])
            y = np.array([r[quantity] for r in sel])
            ax.plot(x, y, ls, color=color, marker=".", label=f"Pattern {pattern}, {model}")
            stopped = np.array([r["terminated_by_contact"] for r in sel])
            if stopped.any():
                ax.plot(x[stopped], y[stopped], "x", color=color, ms=8)
        for pattern, meas in doc["paper_measured"].items():
            ax.plot([measured_x], [meas[quantity]], "o", mfc="none", ms=10,
                    color=_STYLE[("calibrated", int(pattern))][0],
                    label=f"paper, measured, Pattern {pattern}")
        ax.axhline(1.0, color="0.7", lw=0.8)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(f"{label} length / initial")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, loc="best")
    fig.suptitle("x: terminated by the 15 mm strut contact")
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def fig11(doc: dict, path: Path) -> None:
    """Axial and radial ratio over the rubber's natural length at the supply pressure (Fig. 11)."""
    _ratio_figure(doc, "natural_length_sweep", "natural_length_mm", "natural length of rubber thread (mm)",
                  path, doc["parameters"]["natural_length_mm"])


def fig12(doc: dict, path: Path) -> None:
    """Axial and radial ratio over pressure at 50 mm natural length (Fig. 12)."""
    _ratio_figure(doc, "pressure_sweep", "pressure_mpa", "pressure (MPa)", path,
                  doc["parameters"]["supply_pressure_mpa"])


def draw_unit(ax, X: np.ndarray, alpha: float = 1.0) -> None:
    """Draw one unit (struts thick, threads thin) on a 3-D axis; ``X`` is ``(12, 3) float`` in m."""
    P = X / MM
    for a, b in t6.STRUTS:
        ax.plot(*P[[a, b]].T, color="k", lw=3, alpha=alpha)
    for (a, b), c in zip(t6.THREADS, t6.THREAD_CLASS):
        ax.plot(*P[[a, b]].T, color=plt.cm.tab10(c), lw=0.8, alpha=alpha)


def unit_drawings(states, path: Path, title: str = "", n_panels: int = 4) -> None:
    """Fig. 8/9-style drawings of the deformed unit at several pressures.

    Parameters
    ----------
    states : list of (pressure_Pa, (12, 3) float nodes)
    """
    pick = np.unique(np.linspace(0, len(states) - 1, n_panels).round().astype(int))
    fig = plt.figure(figsize=(3.2 * len(pick), 3.6), constrained_layout=True)
    for k, i in enumerate(pick):
        p, X = states[i]
        ax = fig.add_subplot(1, len(pick), k + 1, projection="3d")
        draw_unit(ax, X - X.mean(axis=0))
        ax.set_title(f"{p / MPA:.2f} MPa", fontsize=9)
        ax.set_box_aspect((1, 1, 1))
        lim = 100
        ax.set(xlim=(-lim, lim), ylim=(-lim, lim), zlim=(-lim, lim))
        ax.set_xticks([]), ax.set_yticks([]), ax.set_zticks([])
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path, dpi=100)
    plt.close(fig)


def locomotion_figures(doc: dict, out: Path) -> list[Path]:
    """Figs. 17 and 19 analogues plus progress-over-time curves, from ``locomotion.json``."""
    out = Path(out)
    written = []
    runs = [r for r in doc["runs"] if r.get("error") is None]
    sp = sorted((r["parameters"]["world"]["spacing"] * 1000, r["speed_mm_s"], r["lost_contact"])
                for r in runs if r["scenario"] == "spacing")
    if sp:
        fig, ax = plt.subplots(figsize=(5, 3.6), constrained_layout=True)
        x = [s[0] for s in sp]
        ax.plot(x, [s[1] for s in sp], "o-", color="tab:blue")
        for xi, yi, lost in sp:
            if lost:
                ax.annotate("contact lost", (xi, yi), textcoords="offset points", xytext=(-30, 8), fontsize=8)
        ax.set_xlabel("wall spacing (mm)")
        ax.set_ylabel("speed (mm/s)")
        ax.set_title("Fig. 17: speed over wall spacing (ΔT 2.0 s)")
        ax.grid(alpha=0.3)
        written.append(out / "fig17_spacing_speed.png")
        save_figure(fig, written[-1], dpi=120)
        plt.close(fig)
    fr = [r for r in runs if r["scenario"] == "frequency"]
    if fr:
        fig, ax = plt.subplots(figsize=(5, 3.6), constrained_layout=True)
        for dt in sorted({r["parameters"]["delay_s"] for r in fr}):
            rows = sorted((r["parameters"]["period_s"], r["speed_mm_s"]) for r in fr if r["parameters"]["delay_s"] == dt)
            ax.plot([a for a, _ in rows], [b for _, b in rows], "o-", label=f"Δt = {dt:.1f} s")
        ax.set_xlabel("ΔT (s)")
        ax.set_ylabel("speed (mm/s)")
        ax.set_title("Fig. 19: speed over ΔT at 210 mm")
        ax.legend()
        ax.grid(alpha=0.3)
        written.append(out / "fig19_period_speed.png")
        save_figure(fig, written[-1], dpi=120)
        plt.close(fig)
    other = [r for r in runs if r["scenario"] in ("bend", "vertical", "spacing")]
    if other:
        fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
        for r in other:
            tr = r["trajectory"]
            ax.plot(tr["t_s"], tr["progress_mm"], label=r["name"], lw=1)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("progress along the passage (mm)")
        ax.legend(fontsize=6, ncol=2)
        ax.grid(alpha=0.3)
        written.append(out / "progress.png")
        save_figure(fig, written[-1], dpi=120)
        plt.close(fig)
    return written
