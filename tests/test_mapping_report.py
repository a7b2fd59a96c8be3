"""Real-browser test of the mapping report: headless Chromium loads it offline, draws WebGL, no errors.

Chromium is driven over the DevTools protocol (``--remote-debugging-port`` + the ``websockets``
client): console errors and uncaught exceptions are collected from ``Runtime``/``Log`` events, the
test waits until the page sets ``window.__reportReady``, and it screenshots the 3-D view's
``<div>``.  WebGL runs on SwiftShader (``--use-gl=angle --use-angle=swiftshader
--enable-unsafe-swiftshader``; ``--disable-gpu`` alone would leave plotly's 3-D scene blank).
Without ``websockets`` (declared in the ``dev`` extra) or Chromium the test fails loudly; it never
tests less than the WebGL view.
"""

from __future__ import annotations

import asyncio
import base64
import io
import json
import os
import pathlib
import re
import shutil
import signal
import subprocess
import tempfile
import time
import urllib.request

import numpy as np
import pytest
import trimesh

from mapping import metrics as M
from mapping import reconstruct as RC
from mapping import report

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)
FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--use-gl=angle", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", "--no-first-run", "--no-default-browser-check", "--disable-extensions",
         "--disable-background-networking", "--mute-audio", "--hide-scrollbars", "--window-size=1200,900"]
PAGE_TIMEOUT = 60.0

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (needed for the browser test)")


def _tube(radius: float, length: float = 1.0, m: int = 96, n: int = 40) -> trimesh.Trimesh:
    x = np.linspace(0.0, length, n)
    return RC.tube_mesh(np.stack([x, 0 * x, 0 * x], 1), np.tile([0.0, 1.0, 0.0], (n, 1)),
                        np.tile([0.0, 0.0, 1.0], (n, 1)), np.full((n, m), radius))


def _runs() -> list[dict]:
    """Two analytic runs: a cylinder truth with a 5 mm-offset and a wavy reconstruction."""
    truth = _tube(0.100)
    offset = _tube(0.105)
    wavy = _tube(0.100)
    v = wavy.vertices.copy()
    v[:, 1:] *= (1.0 + 0.08 * np.sin(12.0 * v[:, :1]))
    wavy.vertices = v
    s = np.linspace(0.0, 1.0, 60)
    traj_true = np.stack([s, 0 * s, 0 * s], axis=1)
    runs = []
    for name, recon, drift in (("offset +5 mm", offset, 0.01), ("wavy", wavy, 0.03)):
        traj_est = traj_true + np.stack([0 * s, drift * s, 0.5 * drift * s], axis=1)
        metrics = M.score_reconstruction(recon, truth, n_samples=20_000, seed=0)
        metrics.update(M.score_trajectory(traj_est, traj_true))
        runs.append(dict(name=name, metrics=metrics, recon=recon, truth=truth, traj_est=traj_est, traj_true=traj_true,
                         points=M.sample_surface(recon, 300, seed=1),
                         profile=dict(s_true=s, radius_true=np.full_like(s, 0.1), s_est=s,
                                      radius_est=0.1 + 0.004 * np.sin(8 * s)),
                         anchoring=_anchoring()))
    runs[0]["attribution"] = {  # as metrics.json["attribution"] holds it (mm units)
        "oracle": {"fscore_10mm": 0.923, "chamfer_l1_mm": 3.3, "drift_pct": 0.0},
        "odometry_estimated_shapes_smoother_imu_map": {"drift_pct": 6.74, "ate_mm": 41.5},
        "contact_detection": {"valves": {"precision": 0.698, "recall": 0.874, "f1": 0.776, "onset_delay_s": 0.0},
                              "learned": {"precision": 0.823, "recall": 0.857, "f1": 0.840, "onset_delay_s": 0.073}},
        "recognition": {"mean_mm": 2.59, "median_mm": 1.87, "p95_mm": 7.05}}
    return runs


def _anchoring(T=300, U=5):
    """A synthetic grip pattern: commanded in waves, detected and touching a little later."""
    t = np.arange(T) / 50.0
    valves = ((np.arange(T)[:, None] // 30 + np.arange(U)[None, :]) % U) != 0
    truth = valves & np.roll(valves, 20, axis=0)
    return dict(time=t, valves=valves, detected=truth & np.roll(valves, 25, axis=0), truth=truth)


@pytest.fixture(scope="module")
def report_path(tmp_path_factory) -> pathlib.Path:
    return report.write_report(tmp_path_factory.mktemp("report"), _runs(), title="test report")


def test_report_is_self_contained(report_path):
    text = report_path.read_text(encoding="utf-8")
    assert report_path.stat().st_size < 10e6
    assert not re.search(r"<script[^>]+src=", text), "external script"
    assert not re.search(r"<link[^>]+href=", text), "external stylesheet"
    assert text.count("window.__plotsTotal=8") == 1  # 3-D, trajectory, profile, anchoring per run
    assert "offset +5 mm" in text and "wavy" in text
    assert "Chamfer-L1 (mm)" in text and ">5.00<" in text  # accuracy of the offset run in mm
    # the run's error attribution, contact detection and recognition, as tables
    assert "Error attribution" in text and "odometry_estimated_shapes_smoother_imu_map" in text and ">6.7<" in text
    assert "Contact detection against the true contact" in text and ">0.840<" in text and ">0.073<" in text
    assert "Shape recognition" in text and ">7.05<" in text
    assert text.count("Error attribution") == 1  # only the run that has one


# ----------------------------------------------------------------------------- Chromium driver


def _start_chromium(profile: str) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen([CHROMIUM, *FLAGS, "--remote-debugging-port=0", f"--user-data-dir={profile}",
                             "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # its own process group: helpers are stopped with it
    log, t0 = [], time.time()
    while time.time() - t0 < 30.0:
        line = proc.stderr.readline()
        if not line:
            break
        log.append(line)
        m = re.search(r"DevTools listening on ws://[^:/]+:(\d+)/", line)
        if m:
            return proc, int(m.group(1))
    _stop(proc)
    raise RuntimeError("chromium did not start:\n" + "".join(log))


def _stop(proc: subprocess.Popen) -> None:
    """Stop the Chromium we started and its helper processes (its own process group)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(10)
            time.sleep(0.2)  # let helpers exit before the profile folder is removed
            return
        except subprocess.TimeoutExpired:
            continue


async def _cdp_session(ws_url: str, url: str) -> dict:
    import websockets

    events: list[dict] = []
    async with websockets.connect(ws_url, max_size=2 ** 28) as ws:
        counter = 0

        async def call(method: str, params: dict | None = None) -> dict:
            nonlocal counter
            counter += 1
            my_id = counter
            await ws.send(json.dumps({"id": my_id, "method": method, "params": params or {}}))
            while True:
                msg = json.loads(await asyncio.wait_for(ws.recv(), PAGE_TIMEOUT))
                if msg.get("id") == my_id:
                    if "error" in msg:
                        raise RuntimeError(f"{method}: {msg['error']}")
                    return msg.get("result", {})
                if "method" in msg:
                    events.append(msg)

        async def evaluate(expr: str):
            r = await call("Runtime.evaluate", {"expression": expr, "returnByValue": True, "awaitPromise": True})
            return r.get("result", {}).get("value")

        for domain in ("Runtime", "Log", "Page"):
            await call(f"{domain}.enable")
        await call("Page.navigate", {"url": url})
        t0, ready = time.time(), False
        while time.time() - t0 < PAGE_TIMEOUT:
            if await evaluate("window.__reportReady === true"):
                ready = True
                break
            await asyncio.sleep(0.25)
        # let WebGL finish the frame
        await evaluate("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(1))))")
        info = await evaluate("""(() => {
            const c = document.createElement('canvas');
            const gl = c.getContext('webgl');
            const d = document.getElementById('run0-3d');
            const r = d.getBoundingClientRect();
            return {webgl: !!gl, rect: [r.left + scrollX, r.top + scrollY, r.width, r.height],
                    glCanvases: d.querySelectorAll('.gl-canvas, canvas').length,
                    text: document.body.innerText};
        })()""")
        x, y, w, h = info["rect"]
        shot = await call("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True,
                                                     "clip": {"x": x, "y": y, "width": w, "height": h, "scale": 1}})
        try:  # collect late events
            while True:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 0.3))
                if "method" in msg:
                    events.append(msg)
        except asyncio.TimeoutError:
            pass
    errors = []
    for e in events:
        p = e.get("params", {})
        if e["method"] == "Runtime.exceptionThrown":
            errors.append(json.dumps(p.get("exceptionDetails", {}))[:500])
        elif e["method"] == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            errors.append(json.dumps(p.get("args", []))[:500])
        elif e["method"] == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
            errors.append(p["entry"].get("text", "")[:500])
    return dict(ready=ready, info=info, png=base64.b64decode(shot["data"]), errors=errors)


def _load_with_cdp(path: pathlib.Path) -> dict:
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
        proc, port = _start_chromium(profile)
        try:
            page = None
            for _ in range(40):  # the first tab may take a moment to appear
                targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10))
                page = next((t for t in targets if t.get("type") == "page"), None)
                if page:
                    break
                time.sleep(0.25)
            assert page is not None, f"no page target: {targets}"
            return asyncio.run(_cdp_session(page["webSocketDebuggerUrl"], path.resolve().as_uri()))
        finally:
            _stop(proc)


def test_report_renders_in_headless_chromium(report_path):
    from PIL import Image

    try:
        import websockets  # noqa: F401  (declared in the dev extra: the DevTools client)
    except ImportError:
        pytest.fail("the report's browser test needs websockets (pip install -e '.[dev]'); not testing less")
    result = _load_with_cdp(report_path)
    assert result["ready"], "the page never set window.__reportReady (a figure failed to draw)"
    assert result["errors"] == [], result["errors"]
    info = result["info"]
    assert info["webgl"], "no WebGL context in headless chromium"
    assert "WebGL is not supported" not in info["text"]
    img = np.asarray(Image.open(io.BytesIO(result["png"])).convert("RGB")).astype(float)
    assert img.shape[0] > 200 and img.shape[1] > 200
    assert img.std() > 10.0, "3-D view is blank"
    # the error-coloured mesh is drawn: many saturated (colour-scale) pixels, not just axes and text
    sat = img.max(axis=2) - img.min(axis=2)
    assert np.mean(sat > 60) > 0.05, f"only {np.mean(sat > 60):.3f} of the 3-D view is coloured"
