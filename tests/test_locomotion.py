"""The locomotion experiments' machinery: one short real run per kind, findings, JSON, plots, MP4."""

import json

import pytest

from simdata import locomotion as L


def test_plan_covers_every_scenario_and_rejects_unknown():
    full = L.plan(quick=False)
    assert {r.scenario for r in full} == set(L.SCENARIOS)
    assert len([r for r in full if r.scenario == "spacing"]) == 10  # 150-240 mm in 10 mm steps
    assert len([r for r in full if r.scenario == "frequency"]) == 21  # 7 ΔT x 3 Δt
    assert all(r.duration == 100.0 for r in full if r.scenario == "spacing")  # ten cycles at ΔT 2.0 s
    with pytest.raises(ValueError, match="unknown scenario"):
        L.plan(scenarios=("moonwalk",))


def test_short_runs_write_json_plots_and_video(tmp_path):
    runs = [L.Run("spacing", "spacing_200mm", "walls", {"spacing": 0.2, "length": 1.0}, 0.5, 0.2, 4.0, video=True),
            L.Run("frequency", "frequency_dT0.5_dt0.2", "walls", {"spacing": 0.21, "length": 1.0}, 0.5, 0.2, 4.0)]
    records = [L.run_one(runs[0], tmp_path / "spacing.mp4"), L.run_one(runs[1])]
    for r in records:
        assert r.get("error") is None
        for key in ("scenario", "parameters", "speed_mm_s", "distance_mm", "stalled", "slipped", "fell"):
            assert key in r
    assert records[0]["distance_mm"] > 5  # it crawls forward on its own muscles
    assert (tmp_path / "spacing.mp4").stat().st_size > 10_000
    doc = {"runs": records, "findings": L.findings(records)}
    json.dumps(doc, allow_nan=False)
    from simdata.plots import locomotion_figures

    written = locomotion_figures(doc, tmp_path)
    assert all(p.stat().st_size > 5_000 for p in written) and len(written) == 3
