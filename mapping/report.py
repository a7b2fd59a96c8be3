"""Self-contained offline HTML report of mapping runs (plotly.js embedded once, no CDN).

:func:`write_report` writes ``report.html`` into ``out_dir``: a comparison table with one row per
run (distances in mm), then per run a table of all its scalar metrics, the trajectory (estimated
vs true; top view x-y and side view x-z), the radius profile along the arc length (estimated vs
true), and an interactive 3-D view (WebGL) of the reconstruction over the translucent true wall,
coloured by the distance of each reconstruction vertex to the truth.  Meshes are decimated for
display (:data:`MAX_DISPLAY_FACES` per mesh) so pages stay well under 10 MB (plotly.js itself is
about 4.8 MB).

A *run* is a ``dict``; every key but ``name`` is optional and a missing one skips its plot:

``name`` : str
    Run label.
``metrics`` : dict
    Flat metrics (:func:`mapping.metrics.score_reconstruction`, ``score_trajectory``,
    ``score_profile``), SI units: keys in :data:`LENGTH_KEYS` are metres and shown in mm.
``recon`` : trimesh.Trimesh
    Reconstructed surface.
``truth`` : trimesh.Trimesh
    True wall, cropped to the travelled stretch (:func:`mapping.metrics.crop_truth`).
``points`` : (N, 3) float
    Contact points, shown as small markers.
``vertex_error`` : (v,) float
    Distance of each ``recon`` vertex to the truth, m (default: computed).
``traj_est``, ``traj_true`` : (T, 3) float
    Estimated and true trajectory (e.g. robot centroid), m.
``profile`` : dict
    ``s_true`` (n,), ``radius_true`` (n,), ``s_est`` (m,), ``radius_est`` (m,), m.
``anchoring`` : dict
    ``time`` (T,) s and ``valves``, ``detected``, ``truth`` (T, U) bool: per unit the grip command,
    the contact detector's anchoring and the true bilateral contact.
``attribution`` : dict
    ``metrics.json["attribution"]`` (mm units): shown as the error-attribution, contact-detection
    and recognition tables (:func:`attribution_tables`).

When the page has drawn every figure it sets ``window.__reportReady = true`` (the browser test
waits for it).
"""

from __future__ import annotations

import html
import json
import logging
import math
import pathlib
from typing import Iterable, Sequence

import numpy as np
import trimesh

logger = logging.getLogger(__name__)

MAX_DISPLAY_FACES = 40_000
"""Meshes with more faces are decimated (quadric) for the 3-D view."""
ERROR_RANGE_MM = 20.0
"""Upper end of the error colour scale, mm (errors above are saturated)."""
LENGTH_KEYS = frozenset({
    "accuracy", "completeness", "chamfer_l1", "p95", "p95_accuracy", "p95_completeness",
    "ate", "ate_whole", "ate_unaligned", "mean_error", "max_error", "final_error", "path_length",
    "radius_mae", "radius_rmse", "radius_bias", "radius_max",
    "centerline_mean", "centerline_rmse", "centerline_max",
})
"""Metric keys holding lengths in metres (reported in mm)."""
SUMMARY_COLUMNS: tuple[tuple[str, str], ...] = (
    ("accuracy", "accuracy (mm)"),
    ("completeness", "completeness (mm)"),
    ("chamfer_l1", "Chamfer-L1 (mm)"),
    ("p95", "HD95 (mm)"),
    ("fscore_5mm", "F@5mm"),
    ("fscore_10mm", "F@10mm"),
    ("fscore_20mm", "F@20mm"),
    ("radius_mae", "radius MAE (mm)"),
    ("centerline_mean", "centre-line err (mm)"),
    ("ate", "ATE (mm)"),
    ("drift_pct", "drift (%)"),
    ("rpe_pct", "RPE/m (%)"),
)
"""(key, heading) of the comparison table, in order (columns no run has are left out)."""

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:24px;color:#222;background:#fff}
h1{font-size:22px}h2{font-size:18px;margin-top:36px;border-bottom:1px solid #ddd;padding-bottom:4px}
table{border-collapse:collapse;margin:8px 0 16px 0;font-size:13px}
th,td{border:1px solid #ccc;padding:4px 8px;text-align:right}th{background:#f3f3f3}
td:first-child,th:first-child{text-align:left}
.row{display:flex;flex-wrap:wrap;gap:12px}.fig{border:1px solid #eee}
.note{color:#666;font-size:12px}
"""


def _fmt(key: str, value) -> str:
    """Format one metric value for a table (lengths in mm)."""
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    try:
        v = float(value)
    except (TypeError, ValueError):
        return html.escape(str(value))
    if not math.isfinite(v):
        return "&ndash;"
    if key in LENGTH_KEYS:
        return f"{1000.0 * v:.2f}"
    if key.startswith(("fscore_", "precision_", "recall_")):
        return f"{v:.3f}"
    return f"{v:.3g}"


def _label(key: str) -> str:
    if key in LENGTH_KEYS:
        return f"{key} (mm)"
    return f"{key[:-4]} (%)" if key.endswith("_pct") else key


def _scalar_items(metrics: dict) -> list[tuple[str, object]]:
    out = []
    for k, v in metrics.items():
        if isinstance(v, (int, float, np.integer, np.floating, bool, np.bool_)):
            out.append((k, v))
    return out


def decimate(mesh: trimesh.Trimesh, max_faces: int = MAX_DISPLAY_FACES) -> trimesh.Trimesh:
    """Quadric-decimate a mesh to at most ``max_faces`` faces (open3d); unchanged if already small."""
    if len(mesh.faces) <= max_faces:
        return mesh
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(mesh.vertices, dtype=float)),
                                  o3d.utility.Vector3iVector(np.asarray(mesh.faces, dtype=np.int32)))
    m = m.simplify_quadric_decimation(target_number_of_triangles=int(max_faces))
    return trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.triangles), process=False)


# ----------------------------------------------------------------------------- figures


def _mesh3d(mesh: trimesh.Trimesh, **kw):
    import plotly.graph_objects as go

    v = np.asarray(mesh.vertices, dtype=np.float32)
    f = np.asarray(mesh.faces, dtype=np.int32)
    return go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2], **kw)


def figure_3d(run: dict, max_faces: int = MAX_DISPLAY_FACES, error_range_mm: float = ERROR_RANGE_MM):
    """Plotly 3-D figure: reconstruction coloured by its error over the translucent true wall.

    Returns
    -------
    plotly.graph_objects.Figure or None
        None if the run has neither ``recon`` nor ``truth`` nor ``points``.
    """
    import plotly.graph_objects as go

    traces = []
    truth = run.get("truth")
    recon = run.get("recon")
    if truth is not None and len(truth.faces):
        traces.append(_mesh3d(decimate(truth, max_faces), color="lightgray", opacity=0.25, name="true wall",
                              showlegend=True, hoverinfo="skip", flatshading=False))
    if recon is not None and len(recon.faces):
        shown = decimate(recon, max_faces)
        err = None
        if run.get("vertex_error") is not None and shown is recon:
            err = np.asarray(run["vertex_error"], dtype=float)
        elif truth is not None and len(truth.faces):
            from .metrics import vertex_errors

            err = vertex_errors(shown, truth)
        kw = dict(color="steelblue")
        if err is not None:
            kw = dict(intensity=(1000.0 * err).astype(np.float32), intensitymode="vertex", colorscale="Turbo",
                      cmin=0.0, cmax=float(error_range_mm),
                      colorbar=dict(title=dict(text="error (mm)"), len=0.7))
        traces.append(_mesh3d(shown, name="reconstruction", showlegend=True, opacity=1.0,
                              hovertemplate="error %{intensity:.1f} mm<extra></extra>" if err is not None else None,
                              lighting=dict(ambient=0.6, diffuse=0.6, specular=0.1), **kw))
    pts = run.get("points")
    if pts is not None and len(pts):
        p = np.asarray(pts, dtype=np.float32)
        traces.append(go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="markers", name="contacts",
                                   marker=dict(size=1.5, color="black")))
    if not traces:
        return None
    fig = go.Figure(traces)
    lo = np.min([np.min(t.x) for t in traces]), np.min([np.min(t.y) for t in traces]), np.min([np.min(t.z) for t in traces])
    hi = np.max([np.max(t.x) for t in traces]), np.max([np.max(t.y) for t in traces]), np.max([np.max(t.z) for t in traces])
    ext = np.maximum(np.asarray(hi, dtype=float) - np.asarray(lo, dtype=float), 1e-9)
    ratio = ext / ext.max()
    # look across the longest extent, from above and the side, far enough to see it all
    eye = np.array([0.2, -1.0, 0.65]) if ratio[0] >= ratio[1] else np.array([1.0, 0.2, 0.65])
    fig.update_layout(scene=dict(aspectmode="manual", aspectratio=dict(x=ratio[0], y=ratio[1], z=ratio[2]),
                                 camera=dict(eye=dict(x=eye[0], y=eye[1], z=eye[2]) ),
                                 xaxis_title="x (m)", yaxis_title="y (m)", zaxis_title="z (m)"),
                      height=620, width=1000, margin=dict(l=0, r=0, t=30, b=0),
                      title=dict(text="reconstruction coloured by distance to the true wall"),
                      legend=dict(x=0.0, y=1.0), paper_bgcolor="white")
    return fig


def figure_trajectory(run: dict):
    """Plotly figure: estimated vs true trajectory, top view (x-y) and side view (x-z), in mm.

    Returns
    -------
    plotly.graph_objects.Figure or None
    """
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    est, true = run.get("traj_est"), run.get("traj_true")
    if est is None and true is None:
        return None
    fig = make_subplots(rows=1, cols=2, subplot_titles=("top view (x-y)", "side view (x-z)"), horizontal_spacing=0.08)
    for arr, name, color, dash in ((true, "true", "black", "solid"), (est, "estimated", "crimson", "dash")):
        if arr is None:
            continue
        a = 1000.0 * np.asarray(arr, dtype=float)
        for col, (i, j) in enumerate(((0, 1), (0, 2)), start=1):
            fig.add_trace(go.Scatter(x=a[:, i], y=a[:, j], mode="lines", name=name, legendgroup=name,
                                     showlegend=col == 1, line=dict(color=color, dash=dash)), row=1, col=col)
    fig.update_xaxes(title_text="x (mm)")
    fig.update_yaxes(title_text="y (mm)", scaleanchor="x", scaleratio=1, row=1, col=1)
    fig.update_yaxes(title_text="z (mm)", scaleanchor="x2", scaleratio=1, row=1, col=2)
    fig.update_layout(height=380, width=1000, margin=dict(l=50, r=20, t=40, b=40), title=dict(text="trajectory"))
    return fig


def figure_profile(run: dict):
    """Plotly figure: estimated vs true radius along the arc length, in mm.

    Returns
    -------
    plotly.graph_objects.Figure or None
    """
    import plotly.graph_objects as go

    prof = run.get("profile")
    if not prof:
        return None
    fig = go.Figure()
    if prof.get("s_true") is not None:
        fig.add_trace(go.Scatter(x=1000 * np.asarray(prof["s_true"]), y=1000 * np.asarray(prof["radius_true"]),
                                 mode="lines", name="true", line=dict(color="black")))
    if prof.get("s_est") is not None:
        fig.add_trace(go.Scatter(x=1000 * np.asarray(prof["s_est"]), y=1000 * np.asarray(prof["radius_est"]),
                                 mode="lines+markers", name="estimated", marker=dict(size=3),
                                 line=dict(color="crimson", dash="dash")))
    fig.update_layout(height=320, width=1000, margin=dict(l=50, r=20, t=40, b=40), title=dict(text="radius profile"),
                      xaxis_title="arc length (mm)", yaxis_title="radius (mm)")
    return fig


def figure_anchoring(run: dict):
    """Plotly figure: per unit over time, the grip command, the detected anchoring and the true contact.

    ``run["anchoring"]`` = ``{"time" (T,), "valves" (T, U) bool, "detected" (T, U) bool,
    "truth" (T, U) bool}``; each unit gets three stacked lanes.

    Returns
    -------
    plotly.graph_objects.Figure or None
    """
    import plotly.graph_objects as go

    a = run.get("anchoring")
    if not a:
        return None
    t = np.asarray(a["time"], dtype=float)
    step = max(1, len(t) // 2000)  # at most ~2000 columns per lane keeps the page small
    lanes, labels = [], []
    U = np.asarray(a["valves"]).shape[1]
    for u in range(U):
        for key, lab in (("valves", "commanded"), ("detected", "detected"), ("truth", "true contact")):
            lanes.append(np.asarray(a[key])[::step, u].astype(float))
            labels.append(f"unit {u}: {lab}")
    fig = go.Figure(go.Heatmap(z=np.array(lanes), x=t[::step], y=labels, colorscale=[[0, "#f4f4f4"], [1, "#1f5fa8"]],
                               showscale=False, zmin=0, zmax=1))
    fig.update_layout(height=60 + 18 * len(labels), width=1000, margin=dict(l=140, r=20, t=40, b=40),
                      title=dict(text="anchoring per unit: grip command, detected anchoring, true contact"),
                      xaxis_title="time (s)")
    return fig


# ----------------------------------------------------------------------------- page


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def summary_table(runs: Sequence[dict]) -> str:
    """HTML comparison table: one row per run, the :data:`SUMMARY_COLUMNS` any run has."""
    cols = [(k, lab) for k, lab in SUMMARY_COLUMNS if any(k in (r.get("metrics") or {}) for r in runs)]
    rows = []
    for r in runs:
        m = r.get("metrics") or {}
        rows.append([html.escape(str(r.get("name", "run")))] + [_fmt(k, m[k]) if k in m else "&ndash;" for k, _ in cols])
    return _table(["run"] + [lab for _, lab in cols], rows)


#: Columns of the attribution table: (key in an attribution row, header, format).
ATTRIBUTION_COLUMNS = (("drift_pct", "drift (%)", "{:.1f}"), ("ate_mm", "ATE (mm)", "{:.1f}"),
                       ("fscore_10mm", "F@10", "{:.3f}"), ("chamfer_l1_mm", "Chamfer-L1 (mm)", "{:.1f}"))
#: Columns of the contact-detection table (key, header, format).
DETECTION_COLUMNS = (("precision", "precision", "{:.3f}"), ("recall", "recall", "{:.3f}"), ("f1", "F1", "{:.3f}"),
                     ("onset_delay_s", "onset delay (s)", "{:.3f}"), ("missed_onsets", "missed onsets", "{:.3f}"))


def _cell(row: dict, key: str, fmt: str) -> str:
    v = row.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        return "&ndash;"
    return fmt.format(float(v))


def attribution_tables(attribution: dict) -> str:
    """HTML tables of a run's ``metrics.json["attribution"]`` (mm units): the error attribution
    (one row per stage or odometry variant that has any of :data:`ATTRIBUTION_COLUMNS`), the
    contact detectors against the true contact, and the recogniser's error."""
    parts = []
    rows = [[html.escape(name)] + [_cell(r, k, f) for k, _, f in ATTRIBUTION_COLUMNS]
            for name, r in attribution.items()
            if isinstance(r, dict) and any(k in r for k, _, _ in ATTRIBUTION_COLUMNS)]
    if rows:
        parts.append("<h3>Error attribution</h3>" + _table(["row"] + [h for _, h, _ in ATTRIBUTION_COLUMNS], rows))
    det = attribution.get("contact_detection")
    if isinstance(det, dict) and det:
        rows = [[html.escape(name)] + [_cell(r, k, f) for k, _, f in DETECTION_COLUMNS]
                for name, r in det.items() if isinstance(r, dict)]
        parts.append("<h3>Contact detection against the true contact</h3>"
                     + _table(["detector"] + [h for _, h, _ in DETECTION_COLUMNS], rows))
    rec = attribution.get("recognition")
    if isinstance(rec, dict) and rec:
        parts.append("<h3>Shape recognition</h3>" + _table(
            ["mean (mm)", "median (mm)", "p95 (mm)"], [[_cell(rec, k, "{:.2f}") for k in ("mean_mm", "median_mm", "p95_mm")]]))
    return "".join(parts)


def write_report(out_dir: str | pathlib.Path, runs: list[dict], title: str = "Mapping by touch",
                 filename: str = "report.html", max_faces: int = MAX_DISPLAY_FACES) -> pathlib.Path:
    """Write a self-contained offline HTML report of one or several runs.

    Parameters
    ----------
    out_dir : str or pathlib.Path
        Output folder (created).
    runs : list of dict
        Runs (module docstring for the keys).
    title : str
        Page title.
    filename : str
        File name inside ``out_dir``.
    max_faces : int
        Display decimation limit per mesh.

    Returns
    -------
    pathlib.Path
        The written HTML file.
    """
    from plotly.offline import get_plotlyjs

    if not runs:
        raise ValueError("write_report needs at least one run")
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    config = {"displaylogo": False, "responsive": False}
    parts: list[str] = []
    n_figs = 0

    def add(fig, div_id: str) -> None:
        nonlocal n_figs
        if fig is None:
            return
        parts.append('<div class="fig">' + fig.to_html(
            full_html=False, include_plotlyjs=False, div_id=div_id, config=config,
            post_script="window.__plotsDone=(window.__plotsDone||0)+1;"
                        "if(window.__plotsDone>=window.__plotsTotal){window.__reportReady=true;}") + "</div>")
        n_figs += 1

    parts.append(f"<h1>{html.escape(title)}</h1>")
    parts.append('<p class="note">Distances in mm; F-scores are fractions (d &le; &tau;); ATE is the RMSE after '
                 'rigid alignment on the first 0.1 m of travel; drift = final error / path length. '
                 'Definitions: docs/mapping.md.</p>')
    parts.append("<h2>Summary</h2>" + summary_table(runs))
    for n, run in enumerate(runs):
        name = str(run.get("name", f"run {n}"))
        parts.append(f'<h2 id="run{n}">{html.escape(name)}</h2>')
        items = _scalar_items(run.get("metrics") or {})
        if items:
            half = (len(items) + 1) // 2
            left = [[html.escape(_label(k)), _fmt(k, v)] for k, v in items[:half]]
            right = [[html.escape(_label(k)), _fmt(k, v)] for k, v in items[half:]]
            right += [["", ""]] * (len(left) - len(right))
            parts.append(_table(["metric", "value", "metric", "value"], [a + b for a, b in zip(left, right)]))
        if isinstance(run.get("attribution"), dict):
            parts.append(attribution_tables(run["attribution"]))
        add(figure_3d(run, max_faces), f"run{n}-3d")
        add(figure_trajectory(run), f"run{n}-trajectory")
        add(figure_profile(run), f"run{n}-profile")
        add(figure_anchoring(run), f"run{n}-anchoring")
    head = (f"<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{_CSS}</style>"
            f"<script>window.__plotsTotal={n_figs};window.__plotsDone=0;window.__reportReady={json.dumps(n_figs == 0)};"
            f"</script><script type=\"text/javascript\">{get_plotlyjs()}</script></head><body>")
    page = head + "\n".join(parts) + "</body></html>"
    path = out_dir / filename
    from simdata.io import write_text_atomic

    write_text_atomic(path, page)
    logger.info("wrote %s (%.1f MB, %d runs, %d figures)", path, len(page) / 1e6, len(runs), n_figs)
    return path
