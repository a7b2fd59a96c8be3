"""Shape recognition (recog): models, streaming, checkpoints, baselines."""

import json

import numpy as np
import pytest
import torch

from recog import (GeometricBaseline, MLPBaseline, MLPRecognizer, ModelConfig, ModelError, Normalizer, ShapeLSTM, ShapeTCN,
                   ShapeRecognizer, length_jacobian, load_model, save_model)
from recog import bench
from simdata import frames, t6
from simdata.params import GEOMETRY

L = GEOMETRY.strut_length
L0 = GEOMETRY.natural_length
Q0 = t6.rest_reduced(L)
REST = frames.rest_shape(L)


def synthetic_episodes(rng, n_episodes=4, T=30, n_units=5):
    """Smooth random reduced-coordinate trajectories per unit -> (readings, valves, shapes).

    Returns readings (E, T, U, 24), valves (E, T, U, 2), shapes (E, T, U, 12, 3).
    """
    amp = np.array([0.004, 0.2, 0.05, 0.02])
    t = np.arange(T)[None, :, None, None] * 0.15
    phase = rng.uniform(0, 2 * np.pi, (n_episodes, 1, n_units, 4))
    scale = rng.uniform(0.3, 1.0, (n_episodes, 1, n_units, 4))
    q = Q0 + amp * scale * np.sin(t + phase)  # (E, T, U, 4)
    X = np.array([t6.nodes_from_reduced(qq, L) for qq in q.reshape(-1, 4)]).reshape(q.shape[:3] + (12, 3))
    shapes = frames.to_unit_frame(X)
    readings = np.maximum(t6.thread_lengths(X), L0)
    valves = np.clip(0.5 + 0.5 * np.sin(t * 0.7 + phase[..., :2]), 0.0, 1.0)
    valves = np.broadcast_to(valves, q.shape[:3] + (2,)).copy()
    return readings, valves, shapes


def strut_fix(X):
    """Move each strut's ends symmetrically about its midpoint to length L."""
    X = X.copy()
    for a, b in t6.STRUTS:
        m, d = 0.5 * (X[a] + X[b]), X[a] - X[b]
        d *= L / np.linalg.norm(d) / 2
        X[a], X[b] = m + d, m - d
    return X


@pytest.fixture(scope="module")
def data():
    return synthetic_episodes(np.random.default_rng(0))


# ------------------------------------------------------------------------------------------ config
@pytest.mark.parametrize("bad", [dict(hidden_size=0), dict(hidden_size=2.5), dict(num_layers=3), dict(dropout=1.0),
                                 dict(dropout=-0.1), dict(neighbour_valves=1), dict(residual="yes"),
                                 dict(strut_length=0.0)])
def test_config_validation(bad):
    with pytest.raises(ValueError):
        ModelConfig(**bad)


def test_config_dict_round_trip():
    c = ModelConfig(hidden_size=16, num_layers=2, neighbour_valves=True, dropout=0.1, residual=False)
    assert ModelConfig.from_dict(c.to_dict()) == c
    assert c.n_inputs == 30 and ModelConfig().n_inputs == 26
    with pytest.raises(ValueError, match="unknown"):
        ModelConfig.from_dict({"hidden": 3})


def test_normalizer_fit(data):
    readings, valves, shapes = data
    n = Normalizer.fit(readings, valves, shapes)
    np.testing.assert_allclose(n.reading_mean, readings.reshape(-1, 24).mean(0))
    assert n.shape_mean.shape == (12, 3) and np.all(n.shape_std >= 1e-4) and np.all(n.reading_std >= 1e-3)
    with pytest.raises(ValueError):
        Normalizer(**{**{k: getattr(n, k) for k in ("reading_mean", "valve_mean", "valve_std", "shape_mean",
                                                       "shape_std")}, "reading_std": np.zeros(24)})


# ------------------------------------------------------------------------------------------ models
@pytest.mark.parametrize("cls", [ShapeLSTM, MLPBaseline])
def test_forward_shapes_and_residual_at_zero_weights(cls, data):
    readings, valves, shapes = data
    model = cls(ModelConfig(hidden_size=8), Normalizer.fit(readings, valves, shapes), seed=1)
    out, _ = model(torch.tensor(readings[:2, :7]), torch.tensor(valves[:2, :7]))
    assert out.shape == (2, 7, 5, 12, 3)
    with torch.no_grad():
        model.head.weight.zero_()
        model.head.bias.zero_()
    out, _ = model(readings[:2, :7], valves[:2, :7])
    np.testing.assert_allclose(out.detach().numpy(), np.broadcast_to(REST, out.shape), atol=1e-7)
    np.testing.assert_allclose(frames.to_unit_frame(REST), REST, atol=1e-12)  # rest is in its own frame
    # Non-residual: zero head output is the training-set mean shape.
    model = cls(ModelConfig(hidden_size=8, residual=False), Normalizer.fit(readings, valves, shapes), seed=1)
    with torch.no_grad():
        model.head.weight.zero_()
        model.head.bias.zero_()
    out, _ = model(readings[:1, :3], valves[:1, :3])
    np.testing.assert_allclose(out[0, 0, 0].detach().numpy(), shapes.reshape(-1, 12, 3).mean(0), atol=1e-7)


def test_weights_are_shared_across_units(data):
    readings, valves, _ = data
    model = ShapeLSTM(ModelConfig(hidden_size=8), seed=2)
    perm = [3, 0, 4, 1, 2]
    out, _ = model(readings[:1], valves[:1])
    out_p, _ = model(readings[:1, :, perm], valves[:1, :, perm])
    torch.testing.assert_close(out_p, out[:, :, perm])


def test_neighbour_valve_features():
    model = ShapeLSTM(ModelConfig(hidden_size=4, neighbour_valves=True), seed=0)
    v = torch.arange(10, dtype=torch.float32).reshape(1, 1, 5, 2) / 10
    r = torch.full((1, 1, 5, 24), 0.08)
    f = model.features(r, v)
    n = model.normalizer
    norm = lambda x: (np.asarray(x) - n.valve_mean) / n.valve_std  # noqa: E731
    assert f.shape == (1, 1, 5, 30)
    np.testing.assert_allclose(f[0, 0, 0, 26:28], norm([0.0, 0.0]), atol=1e-6)  # no unit k-1: zeros
    np.testing.assert_allclose(f[0, 0, 2, 26:28], norm(v[0, 0, 1]), atol=1e-6)
    np.testing.assert_allclose(f[0, 0, 2, 28:30], norm(v[0, 0, 3]), atol=1e-6)
    np.testing.assert_allclose(f[0, 0, 4, 28:30], norm([0.0, 0.0]), atol=1e-6)  # no unit k+1


@pytest.mark.parametrize("make", [
    lambda n: ShapeLSTM(ModelConfig(), n, seed=3),
    lambda n: ShapeLSTM(ModelConfig(hidden_size=16, num_layers=2, neighbour_valves=True, dropout=0.2), n, seed=3),
    lambda n: MLPBaseline(ModelConfig(hidden_size=16, neighbour_valves=True), n, seed=3),
    lambda n: ShapeLSTM(ModelConfig(hidden_size=16, sigma=True), n, seed=3),
    lambda n: ShapeLSTM(ModelConfig(hidden_size=16, encoder=24, sigma=True), n, seed=3),
    lambda n: MLPBaseline(ModelConfig(hidden_size=16, history=4, sigma=True), n, seed=3),
    lambda n: ShapeTCN(ModelConfig(hidden_size=16, levels=3, sigma=True), n, seed=3),
    lambda n: MLPBaseline(ModelConfig(hidden_size=16, sigma=True, unplay=0.015, unplay_threshold=2e-4), n, seed=3),
])
def test_streaming_equals_batched(make, data):
    readings, valves, shapes = data
    model = make(Normalizer.fit(readings, valves, shapes))
    model.train()  # the recognizer must switch dropout off itself
    rec = ShapeRecognizer(model, n_units=5)
    batched = rec.predict(readings[0], valves[0])
    assert batched.shape == (30, 5, 12, 3) and batched.dtype == np.float64
    rec.reset()
    streamed = np.stack([rec.step(readings[0, k], valves[0, k]) for k in range(15)])
    rec.predict(readings[1], valves[1])  # a batched call in between leaves the stream alone
    streamed = np.concatenate([streamed, np.stack([rec.step(readings[0, k], valves[0, k]) for k in range(15, 30)])])
    np.testing.assert_allclose(streamed, batched, atol=1e-5, rtol=0)
    assert np.max(np.abs(streamed - batched)) < 1e-6
    rec.reset()
    np.testing.assert_allclose(rec.step(readings[0, 0], valves[0, 0]), batched[0], atol=1e-5)


def test_recognizer_checks_shapes():
    rec = ShapeRecognizer(ShapeLSTM(seed=0))
    with pytest.raises(ValueError, match="readings"):
        rec.step(np.zeros((4, 24)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="valves"):
        rec.step(np.full((5, 24), 0.08), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="valves"):
        rec.predict(np.full((3, 5, 24), 0.08), np.zeros((2, 5, 2)))
    # a NaN reading is refused before it reaches the recurrent state: the stream goes on unharmed
    r, v = np.full((5, 24), 0.08), np.zeros((5, 2))
    first = rec.step(r, v)
    bad = r.copy()
    bad[2, 7] = np.nan
    with pytest.raises(ValueError, match="readings contain NaN"):
        rec.step(bad, v)
    with pytest.raises(ValueError, match="valves contain NaN"):
        rec.predict(np.full((3, 5, 24), 0.08), np.full((3, 5, 2), np.inf))
    second = rec.step(r, v)
    rec.reset()
    np.testing.assert_array_equal(np.stack([rec.step(r, v), rec.step(r, v)]), np.stack([first, second]))


def test_tiny_overfit_lowers_loss(data):
    readings, valves, shapes = data
    model = ShapeLSTM(ModelConfig(hidden_size=32), Normalizer.fit(readings, valves, shapes), seed=4)
    r, v, s = (torch.tensor(x, dtype=torch.float32) for x in data)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(100):
        opt.zero_grad()
        pred, _ = model(r, v)
        loss = model.normalised_mse(pred, s)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0], (losses[0], losses[-1])


# ------------------------------------------------------------------------------------------ checkpoints
@pytest.mark.parametrize("cls", [ShapeLSTM, MLPBaseline])
def test_save_load_round_trip(cls, data, tmp_path):
    readings, valves, shapes = data
    model = cls(ModelConfig(hidden_size=16, num_layers=2, neighbour_valves=True), seed=5)
    norm = Normalizer.fit(readings, valves, shapes)
    save_model(tmp_path / "ckpt", model, norm, model.config, extra={"epoch": 3, "dataset": "synthetic"})
    loaded, meta = load_model(tmp_path / "ckpt")
    assert type(loaded) is cls and loaded.config == model.config and not loaded.training
    assert meta["format"] == "tensegrity-shape-lstm" and meta["format_version"] == 1 and meta["kind"] == cls.kind
    assert meta["extra"] == {"epoch": 3, "dataset": "synthetic"}
    assert loaded.normalizer.allclose(norm)
    model.set_normalizer(norm)
    model.eval()
    a = ShapeRecognizer(model).predict(readings[0], valves[0])
    b = ShapeRecognizer(loaded).predict(readings[0], valves[0])
    np.testing.assert_array_equal(a, b)


def _checkpoint(tmp_path, hidden=8):
    path = tmp_path / "ckpt"
    save_model(path, ShapeLSTM(ModelConfig(hidden_size=hidden), seed=6))
    return path


def _expect_error(path, fragment, name):
    with pytest.raises(ModelError) as err:
        load_model(path)
    msg = str(err.value)
    assert "\n" not in msg and name in msg and fragment in msg, msg
    assert isinstance(err.value, ValueError)


def test_corrupt_weights_raise_model_error(tmp_path):
    path = _checkpoint(tmp_path)
    w = path / "model.safetensors"
    blob = bytearray(w.read_bytes())
    blob[len(blob) // 2] ^= 0xFF  # flip bits in the payload: only the checksum can see it
    w.write_bytes(bytes(blob))
    _expect_error(path, "checksum", "model.safetensors")
    # Without the checksum, a garbage or truncated file still fails as a file error, never unpickled.
    meta = json.loads((path / "model.json").read_text())
    del meta["weights_sha256"]
    (path / "model.json").write_text(json.dumps(meta))
    w.write_bytes(b"\x80\x04not a safetensors file at all")
    _expect_error(path, "safetensors", "model.safetensors")
    torch.save({"x": torch.zeros(2)}, w)  # a pickle in disguise
    _expect_error(path, "safetensors", "model.safetensors")
    w.unlink()
    _expect_error(path, "missing", "model.safetensors")


@pytest.mark.parametrize("edit, fragment", [
    (lambda m: m.update(format_version=2), "format_version 2"),
    (lambda m: m.update(format="something-else"), "format"),
    (lambda m: m.update(kind="transformer"), "kind"), (lambda m: m.update(kind=["lstm"]), "kind"),
    (lambda m: m["config"].update(hidden_size=32), "shape"),
    (lambda m: m["config"].update(num_layers=2), "missing"),
    (lambda m: m["config"].update(hidden_size=-1), "bad config"),
    (lambda m: m["config"].update(colour="red"), "bad config"),
])
def test_wrong_metadata_raises_model_error(tmp_path, edit, fragment):
    path = _checkpoint(tmp_path)
    meta = json.loads((path / "model.json").read_text())
    edit(meta)
    (path / "model.json").write_text(json.dumps(meta))
    _expect_error(path, fragment, "model.json")


def test_missing_or_broken_json_raises_model_error(tmp_path):
    path = _checkpoint(tmp_path)
    (path / "model.json").write_text("{not json")
    _expect_error(path, "not valid JSON", "model.json")
    (path / "model.json").unlink()
    _expect_error(path, "missing", "model.json")
    _expect_error(tmp_path / "nowhere", "not found", "nowhere")


def test_save_rejects_unserialisable_extra(tmp_path):
    with pytest.raises(ValueError, match="JSON"):
        save_model(tmp_path / "c", ShapeLSTM(seed=0), extra={"x": object()})
    assert not (tmp_path / "c" / "model.json").exists()


# ------------------------------------------------------------------------------------------ baselines
def test_geometric_baseline_recovers_exact_shapes():
    """Exact lengths of a random valid shape -> the shape, from a start within 1 mm (streaming)."""
    rng = np.random.default_rng(7)
    geo = GeometricBaseline(n_units=1)
    n = 0
    while n < 10:
        dq = np.array([0.004, 0.15, 0.1, 0.015]) * rng.uniform(-1, 1, 4)
        X = strut_fix(t6.nodes_from_reduced(Q0 + dq, L) + 0.003 * rng.standard_normal((12, 3)))
        X = X @ np.linalg.qr(rng.standard_normal((3, 3)))[0].T + rng.standard_normal(3)  # any pose
        lengths = t6.thread_lengths(X)
        if lengths.min() < L0 + 3e-3:  # a slack thread carries no length: not exactly recoverable
            continue
        if np.linalg.svd(length_jacobian(X), compute_uv=False)[-1] < 0.03:
            continue  # near a self-stressed state a twin shape lies within the start's reach (see below)
        truth = frames.to_unit_frame(X)
        start = strut_fix(truth + 0.001 * rng.standard_normal((12, 3)))
        shape, cost = geo.solve_unit(lengths, start)
        assert np.max(np.abs(shape - truth)) < 1e-4 and cost < 1e-16
        n += 1


def test_geometric_baseline_tracks_a_pressure_ramp():
    """From rest through the static model's Pattern 1 and Pattern 2 deformations (0 -> 0.4 MPa)."""
    from simdata import statics
    from simdata.materials import load_materials
    from simdata.params import FRICTION

    mats = load_materials()
    X = np.stack([np.stack([e.nodes for e in statics.Solver(statics.UnitModel(mats, FRICTION, p)).sweep(
        np.linspace(0.0, 0.4e6, 5))]) for p in (1, 2)], axis=1)  # (5 steps, 2 units, 12, 3)
    geo = GeometricBaseline(n_units=2)
    out = geo.predict(t6.thread_lengths(X), np.zeros((5, 2, 2)))
    assert out.shape == (5, 2, 12, 3)
    assert np.max(np.abs(out - frames.to_unit_frame(X))) < 1e-4
    # Every contact-free equilibrium is self-stressed (muscles pull along thread/strut lines), so its
    # length jacobian has rank 29: one deformation the readings fix only to second order.
    assert max(np.linalg.svd(length_jacobian(x), compute_uv=False)[-1] for x in X.reshape(-1, 12, 3)) < 1e-6


def test_thread_lengths_leave_a_twin_near_rest():
    """The documented limit: a shape just off the rest state has a twin with exactly the same 30
    lengths a few mm away, and a solve from rest may land on either (geometry alone cannot decide)."""
    assert np.linalg.matrix_rank(length_jacobian(REST), tol=1e-9) == 29  # rest: one infinitesimal mechanism
    X = t6.nodes_from_reduced(Q0 + 0.1 * np.array([0.27 * 0.004, -0.46 * 0.3, 0.0, -0.97 * 0.03]), L)
    assert np.linalg.matrix_rank(length_jacobian(X), tol=1e-9) == 30  # the truth itself is isolated
    twin, cost = GeometricBaseline(n_units=1).solve_unit(t6.thread_lengths(X))  # from rest
    np.testing.assert_allclose(t6.thread_lengths(twin), t6.thread_lengths(X), atol=1e-9)
    np.testing.assert_allclose(t6.strut_lengths(twin), L, atol=1e-9)
    assert np.max(np.abs(twin - frames.to_unit_frame(X))) > 1e-3


def test_geometric_baseline_slack_is_an_inequality():
    dq = np.array([0.0075, -0.4414, -0.0983, -0.035])  # six threads end below l0 (slack)
    X = np.stack([t6.nodes_from_reduced(Q0 + s * dq, L) for s in np.linspace(0.0, 1.0, 12)])
    true = t6.thread_lengths(X[-1])
    assert np.sum(true < L0) == 6
    readings = np.maximum(t6.thread_lengths(X), L0)
    geo = GeometricBaseline(n_units=1)
    shape = geo.predict(readings[:, None], np.zeros((12, 1, 2)))[-1, 0]
    est = t6.thread_lengths(shape)
    taut = readings[-1] > L0 + geo.slack_tol
    np.testing.assert_allclose(est[taut], readings[-1, taut], atol=1e-6)
    assert np.all(est[~taut] <= L0 + 1e-6)
    np.testing.assert_allclose(t6.strut_lengths(shape), L, atol=1e-6)


def test_baselines_share_the_interface(data):
    readings, valves, _ = data
    mlp = MLPBaseline(ModelConfig(hidden_size=8), seed=8)
    out, state = mlp(readings[:1], valves[:1])
    assert out.shape == (1, 30, 5, 12, 3) and state is None
    for rec in (MLPRecognizer(mlp, n_units=5), GeometricBaseline(n_units=5)):
        rec.reset()
        assert rec.step(readings[0, 0], valves[0, 0]).shape == (5, 12, 3)
        assert rec.predict(readings[0, :3], valves[0, :3]).shape == (3, 5, 12, 3)


# ------------------------------------------------------------------------------------------ speed, output
def test_step_is_fast():
    t = bench.time_step(ShapeRecognizer(ShapeLSTM(seed=0), n_units=5), n_steps=300, warmup=30, threads=1)
    assert t["median_s"] < 5e-3, t  # lenient; ~35 us measured on one core
    assert torch.get_num_threads() >= 1


def test_prints_nothing(capsys, tmp_path, data):
    readings, valves, _ = data
    model = ShapeLSTM(ModelConfig(hidden_size=8), seed=9)
    save_model(tmp_path / "c", model, extra={"note": "quiet"})
    loaded, _ = load_model(tmp_path / "c")
    rec = ShapeRecognizer(loaded)
    rec.step(readings[0, 0], valves[0, 0])
    rec.predict(readings[0, :2], valves[0, :2])
    GeometricBaseline().step(readings[0, 0], valves[0, 0])
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""


def _bend_crawl(seed: int, duration: float = 6.0):
    """A fresh crawl (master seed not used for the shipped data) in a seeded channel, started with
    the robot's rear end around the end of the straight lead-in, so that it crawls in the bend."""
    import dataclasses

    from simdata import worlds as W
    from simdata.generate import GenerateConfig, draw_episode, simulate_episode, START_MARGIN

    config = GenerateConfig(episodes=1, worlds=("channel",), seed=seed, duration=duration, eval_duration=0.0)
    spec = draw_episode(config, 0)
    p = spec.world_params
    length = p["lead_in"] + p["bend_radius"] * np.radians(p["angle_deg"]) + p["lead_out"]
    hi = length - START_MARGIN
    starts = p["lead_in"] + np.array([-0.2, -0.15, -0.25, -0.1, -0.3, -0.05, -0.35, 0.0, -0.4, 0.1, 0.2])
    u = tuple(float(np.clip((s - W.DEFAULT_START_S) / (hi - W.DEFAULT_START_S), 0.0, 1.0)) for s in starts)
    spec = dataclasses.replace(spec, start_u=u)
    arrays, attrs = simulate_episode(config, spec)
    return arrays, attrs, p


def test_shipped_default_model_recognises_a_fresh_crawl():
    """The shipped model loads without pickle, is small, and tracks a crawl in an unseen cave."""
    import recog
    from simdata.generate import GenerateConfig, draw_episode, simulate_episode

    files = sorted(p.name for p in recog.DEFAULT_MODEL_DIR.iterdir())
    assert files == ["model.json", "model.safetensors"]
    assert sum(p.stat().st_size for p in recog.DEFAULT_MODEL_DIR.iterdir()) < 5e6
    net = recog.load_default()
    assert isinstance(net, ShapeLSTM)
    # A seed the training set (seed 1) did not use; 4 s of crawling into a cave with the default
    # sensor.  From the entrance: a unit jammed in a tight bend is a known hard case (docs/training.md).
    config = GenerateConfig(episodes=1, worlds=("cave",), seed=987, duration=4.0, eval_duration=0.0, random_start=False)
    arrays, _ = simulate_episode(config, draw_episode(config, 0))
    pred = ShapeRecognizer(net, n_units=5).predict(arrays["thread/reading"], arrays["valves"])
    err = np.linalg.norm(pred - arrays["nodes/unit"], axis=-1)[25:]  # after a 0.5 s warm-up
    rest = np.linalg.norm(REST - arrays["nodes/unit"], axis=-1)[25:]
    assert err.mean() < 2.0e-3, err.mean()
    assert err.mean() < 0.25 * rest.mean()  # far better than guessing the rest shape


@pytest.mark.parametrize("make", [
    lambda n: ShapeLSTM(ModelConfig(hidden_size=16, sigma=True), n, seed=3),
    lambda n: MLPBaseline(ModelConfig(hidden_size=16, history=3, sigma=True), n, seed=4),
    lambda n: ShapeTCN(ModelConfig(hidden_size=16, levels=2, sigma=True), n, seed=4),
])
def test_sigma_head_streams_saves_and_keeps_the_shapes_api(make, data, tmp_path):
    """The uncertainty head: forward still returns (shapes, state); the std comes from the
    explicit flag / method, equal in streaming and batched use, and survives save/load."""
    readings, valves, shapes = data
    model = make(Normalizer.fit(readings, valves, shapes))
    model.set_sigma_scale(1.7)
    with torch.no_grad():
        model.sigma_head.bias.normal_(0.0, 0.3, generator=torch.Generator().manual_seed(0))
    out = model(torch.as_tensor(readings[:1]), torch.as_tensor(valves[:1]))
    assert len(out) == 2 and out[0].shape == (1, 30, 5, 12, 3)
    s1, sig, _ = model.forward_sigma(torch.as_tensor(readings[:1]), torch.as_tensor(valves[:1]))
    assert sig.shape == (1, 30, 5, 12) and bool((sig > 0).all())
    torch.testing.assert_close(s1, out[0])
    rec = ShapeRecognizer(model, n_units=5)
    assert rec.has_sigma and rec.last_sigma is None
    batched, bsig = rec.predict(readings[0], valves[0], return_sigma=True)
    streamed = []
    for k in range(30):
        rec.step(readings[0, k], valves[0, k])
        streamed.append(rec.last_sigma.copy())
    np.testing.assert_allclose(np.stack(streamed), bsig, rtol=1e-4, atol=1e-9)
    save_model(tmp_path / "m", model)
    back, meta = load_model(tmp_path / "m")
    assert meta["config"]["sigma"] is True and float(back.sigma_scale) == pytest.approx(1.7)
    _, sig2, _ = back.forward_sigma(torch.as_tensor(readings[:1]), torch.as_tensor(valves[:1]))
    torch.testing.assert_close(sig2, sig)
    with pytest.raises(ValueError, match="uncertainty"):
        ShapeRecognizer(ShapeLSTM(seed=0)).predict(readings[0], valves[0], return_sigma=True)


def test_shipped_model_stays_on_target_through_a_bend():
    """The shipped model (trained on seed-1 data) on a fresh crawl in an unseen channel whose robot
    sits across the end of the lead-in and the bend: mean node error under the 1.3 mm target and
    p95 under 4 mm (default sensor), with a calibrated uncertainty."""
    import recog

    from simdata import worlds as W

    arrays, attrs, p = _bend_crawl(seed=4242)
    assert attrs["episode"]["start_s"] >= p["lead_in"] - 0.4  # the robot (~0.45 m) reaches into the bend
    world = W.world_from_dict(attrs["world"])
    front = arrays["nodes/world"].reshape(len(arrays["time"]), -1, 3)
    s_nodes = world.nearest_centerline(front.reshape(-1, 3)).s.reshape(len(front), -1)
    in_bend = (s_nodes > p["lead_in"]) & (s_nodes < p["lead_in"] + p["bend_radius"] * np.radians(p["angle_deg"]))
    assert in_bend.mean() > 0.4, in_bend.mean()  # measured 0.67 of the node-frames in the curved stretch
    net = recog.load_default()
    rec = ShapeRecognizer(net, n_units=5)
    pred, sigma = rec.predict(arrays["thread/reading"], arrays["valves"], return_sigma=True)
    err = np.linalg.norm(pred - arrays["nodes/unit"], axis=-1)[25:]
    assert err.mean() < 1.3e-3 and np.percentile(err, 95) < 4.0e-3, (err.mean(), np.percentile(err, 95))
    z = np.abs(pred - arrays["nodes/unit"])[25:] / sigma[25:, ..., None]
    assert 0.5 < np.mean(z < 1) < 0.85 and np.mean(z < 2) > 0.85, (np.mean(z < 1), np.mean(z < 2))
    mlp = recog.load_default_mlp()
    assert isinstance(mlp, MLPBaseline)


def test_tcn_is_causal_and_sees_its_receptive_field(data):
    """An input change at frame t moves the TCN's output from t on, never before, and not after
    the receptive field has passed; the kinds refuse each other's depth settings."""
    readings, valves, shapes = data
    model = ShapeTCN(ModelConfig(hidden_size=16, levels=3), Normalizer.fit(readings, valves, shapes), seed=1).eval()
    assert model.receptive_field == 1 + 2 * (1 + 2 + 4)
    r = torch.as_tensor(readings[:1]).repeat(1, 2, 1, 1)  # 60 frames
    v = torch.as_tensor(valves[:1]).repeat(1, 2, 1, 1)
    r2 = r.clone()
    r2[0, 20, 2, 5] += 0.004
    with torch.no_grad():
        a, _ = model(r, v)
        b, _ = model(r2, v)
    moved = (a - b).abs().amax(dim=(2, 3, 4))[0]
    assert float(moved[:20].max()) == 0.0
    assert float(moved[20]) > 0.0 and float(moved[20 + model.receptive_field - 1]) > 0.0
    assert float(moved[20 + model.receptive_field:].max()) == 0.0
    with pytest.raises(ValueError, match="levels"):
        ShapeTCN(ModelConfig(hidden_size=16))
    with pytest.raises(ValueError, match="levels"):
        MLPBaseline(ModelConfig(hidden_size=16, levels=2))
    with pytest.raises(ValueError, match="levels"):
        ShapeLSTM(ModelConfig(hidden_size=16, levels=2))


def test_the_sensor_front_end_runs_before_the_network_from_the_start_of_a_sequence(data):
    """``ModelConfig.unplay``: the recogniser feeds the network ``PlayInverse`` of the readings,
    carried from the first frame, and the setting survives a save and load."""
    import tempfile

    from simdata.sensors import PlayInverse

    readings, valves, shapes = data
    cfg = ModelConfig(hidden_size=16, unplay=0.015, unplay_threshold=2e-4)
    model = MLPBaseline(cfg, Normalizer.fit(readings, valves, shapes), seed=3)
    got = ShapeRecognizer(model, n_units=5).predict(readings[0], valves[0])
    inv = PlayInverse(0.015, 2e-4).apply(readings[0]).astype(np.float32)
    assert not np.allclose(inv, readings[0])  # the front end does something on these readings
    with torch.inference_mode():
        want = model(torch.from_numpy(inv)[None], torch.from_numpy(valves[0].astype(np.float32))[None])[0][0].numpy()
    np.testing.assert_allclose(got, want, atol=1e-6)
    plain = MLPBaseline(ModelConfig(hidden_size=16), model.normalizer, seed=3)
    plain.load_state_dict(model.state_dict())
    assert np.abs(ShapeRecognizer(plain, n_units=5).predict(readings[0], valves[0]) - got).max() > 1e-6
    with tempfile.TemporaryDirectory() as tmp:
        save_model(tmp, model)
        loaded, meta = load_model(tmp)
        assert meta["config"]["unplay"] == 0.015 and loaded.config.unplay_threshold == 2e-4
        np.testing.assert_allclose(ShapeRecognizer(loaded, n_units=5).predict(readings[0], valves[0]), got, atol=1e-6)
    with pytest.raises(ValueError, match="unplay"):
        ModelConfig(unplay=1.5)
