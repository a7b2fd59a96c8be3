"""Can history correct a memoryless recogniser?  A temporal corrector on top of a frozen MLP.

The memory models trained from scratch (LSTM, window-MLP, TCN) all lose to the memoryless MLP at
equal budget (``docs/training.md``).  This experiment asks the question the other way round: given
the trained MLP's shapes, does a causal network that sees the recent history of its inputs and
outputs lower the error, and by how much more than the same network without history?

The corrector takes, per unit and frame, the MLP's normalised input features (readings, valves)
and its normalised output (36 coordinates), and predicts the MLP's residual in normalised units:
``levels`` residual blocks of :mod:`recog.tcn` (causal, kernel 3, dilations 1, 2, 4, ...), or with
``--no-memory`` the same depth of per-frame blocks (kernel 1: the same refinement without
history), a zero-initialised head, MSE, AdamW with a cosine schedule.  Trained on the training
splits (recorded readings, or with ``--resample N`` readings re-made from the true lengths with
fresh sensor noise and drift every N steps), scored on the val and test splits, all frames, units
and nodes.  ``--ema 10,60`` appends causal moving averages of the inputs (minutes of context).

    .venv/bin/python bench/residual_memory.py --mlp recog/default_mlp \\
        --data /work/data/rec2_v1 /work/data/rec6 [--levels 5] [--no-memory] [--steps 1500] [--seed 0] \\
        [--resample 250] [--ema 10,60]

Prints the val error every 250 steps, then mean / p95 node error (mm) of the corrected and of the
plain MLP per split, and writes them as one JSON line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import pathlib
import sys

import numpy as np
import scipy.signal
import torch
from torch import nn

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import recog  # noqa: E402
from recog.tcn import CausalBlock  # noqa: E402
from simdata.dataset import Dataset  # noqa: E402
from training.data import join_splits, load_split  # noqa: E402
from training.evaluate import readings_at_level  # noqa: E402


class _FrameBlock(nn.Module):
    """A :class:`recog.tcn.CausalBlock` with kernel 1: the same depth and nonlinearity, no history."""

    def __init__(self, width: int):
        super().__init__()
        self.conv, self.mix, self.act = nn.Conv1d(width, width, 1), nn.Conv1d(width, width, 1), nn.GELU()

    def forward(self, x, past):
        return x + self.mix(self.act(self.conv(self.act(x)))), None


class Corrector(nn.Module):
    """(N, T, F) features -> (N, T, 36) residual of the MLP, normalised."""

    def __init__(self, n_in: int, width: int, levels: int, memory: bool):
        super().__init__()
        self.inp = nn.Linear(n_in, width)
        self.blocks = nn.ModuleList(CausalBlock(width, 2 ** i, 0.0) if memory else _FrameBlock(width) for i in range(levels))
        self.head = nn.Linear(width, 36)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def forward(self, x):
        h = self.inp(x).transpose(1, 2)
        for b in self.blocks:
            h, _ = b(h, None)
        return self.head(nn.functional.gelu(h).transpose(1, 2))


def causal_ema(x: np.ndarray, starts: np.ndarray, tau_frames: float) -> np.ndarray:
    """Per episode, the causal exponential moving average of ``x`` (N, ...) with time constant ``tau_frames``.

    Starts at each episode's first frame (no look-ahead, no carry-over between episodes); float32.
    """
    a = 1.0 / max(tau_frames, 1.0)
    out = np.empty_like(x, dtype=np.float32)
    for e in range(len(starts) - 1):
        lo, hi = int(starts[e]), int(starts[e + 1])
        if hi <= lo:
            continue
        # y[k] = (1 - a) y[k-1] + a x[k]: scipy's lfilter runs it in C, started at x[lo]
        seg = x[lo:hi].reshape(hi - lo, -1).astype(np.float64)
        zi = (1.0 - a) * seg[:1]  # so that y[lo] = x[lo]
        y, _ = scipy.signal.lfilter([a], [1.0, -(1.0 - a)], seg, axis=0, zi=zi)
        out[lo:hi] = y.reshape(x[lo:hi].shape)
    return out


def mlp_features(mlp, split, ema_s: tuple = (), rate: float = 50.0) -> tuple[np.ndarray, np.ndarray]:
    """The frozen MLP's shapes (N, U, 12, 3) and the corrector's inputs (N, U, F) of a split.

    ``ema_s``: time constants (s) of causal moving averages of those inputs appended to them
    (minutes of context the corrector's 1.26 s receptive field does not see: the sensor drift).
    """
    parts_s, parts_x = [], []
    with torch.inference_mode():  # the MLP is memoryless: chunks of the concatenated episodes are exact
        for a in range(0, len(split.readings), 20000):
            r = torch.from_numpy(split.readings[a:a + 20000])[None]
            v = torch.from_numpy(split.valves[a:a + 20000])[None]
            parts_s.append(mlp(r, v)[0][0].numpy())
            parts_x.append(mlp.features(r, v)[0].numpy())
    shapes, x = np.concatenate(parts_s), np.concatenate(parts_x)
    z = (shapes - mlp.norm_shape_mean.numpy()) / mlp.norm_shape_std.numpy()
    feats = np.concatenate([x, z.reshape(len(z), z.shape[1], 36)], axis=-1).astype(np.float32)
    if ema_s:
        feats = np.concatenate([feats] + [causal_ema(feats, split.starts, tau * rate) for tau in ema_s], axis=-1)
    return shapes, feats


def corrected(net, mlp, split, shapes, feats) -> np.ndarray:
    """Corrected shapes of every frame, each episode from a fresh (repeated-first-frame) history."""
    std = mlp.norm_shape_std.numpy()
    out = np.empty_like(shapes)
    with torch.inference_mode():
        for e in range(split.n_episodes):
            a, b = int(split.starts[e]), int(split.starts[e + 1])
            corr = net(torch.from_numpy(feats[a:b]).transpose(0, 1)).transpose(0, 1).numpy()
            out[a:b] = shapes[a:b] + corr.reshape(b - a, -1, 12, 3) * std
    return out


def errors(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    return 1000.0 * np.linalg.norm(pred - true, axis=-1).ravel()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mlp", default=str(recog.DEFAULT_MLP_DIR), help="MLP model directory or run")
    p.add_argument("--data", nargs="+", required=True)
    p.add_argument("--levels", type=int, default=5)
    p.add_argument("--width", type=int, default=64)
    p.add_argument("--no-memory", action="store_true", help="per-frame blocks of the same depth (the control)")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--window", type=int, default=100)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--ema", default="", help="comma-separated time constants, s, of causal moving averages of the "
                   "inputs added to them (e.g. 10,60: minutes of context for the drift)")
    p.add_argument("--resample", type=int, default=0, metavar="N",
                   help="every N steps, re-make the training readings from the true lengths with the default sensor "
                        "(fresh noise and drift, as recog-train's resample_sensor does)")
    p.add_argument("--save", type=pathlib.Path, default=None, help="write the corrector's weights here (safetensors)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    mlp = recog.load_model_dir(recog.resolve_model_dir(args.mlp))[0].eval()
    for q in mlp.parameters():
        q.requires_grad_(False)
    splits = {name: join_splits([load_split(d, name, with_lengths=(name == "train" and args.resample > 0))
                                 for d in args.data]) for name in ("train", "val", "test")}
    ema = tuple(float(x) for x in args.ema.split(",") if x.strip())
    rate = Dataset(args.data[0]).rate_hz
    cache = {name: mlp_features(mlp, splits[name], ema, rate) for name in ("val", "test")}
    tr = splits["train"]

    def train_targets(draw: int):
        """Inputs and residual targets of the training split: its recorded readings (draw 0), or
        readings re-made from its true lengths with the default sensor (fresh noise and drift)."""
        sp = tr
        if draw:
            fresh = readings_at_level(tr, "default", rate, seed=1000 * args.seed + draw)
            sp = dataclasses.replace(tr, readings=fresh.astype(np.float32))
        shapes, X = mlp_features(mlp, sp, ema, rate)
        return X, ((tr.shapes - shapes) / mlp.norm_shape_std.numpy()).reshape(len(X), -1, 36).astype(np.float32)

    X_tr, R_tr = train_targets(0)
    net = Corrector(X_tr.shape[-1], args.width, args.levels, memory=not args.no_memory)
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-4)
    W = args.window
    starts = [s for e in range(tr.n_episodes) for s in range(int(tr.starts[e]), int(tr.starts[e + 1]) - W, W // 2)]

    def val_mean() -> float:
        net.eval()
        sp = splits["val"]
        e = errors(corrected(net, mlp, sp, *cache["val"]), sp.shapes).mean()
        net.train()
        return float(e)

    for step in range(1, args.steps + 1):
        if args.resample and step > 1 and step % args.resample == 1:
            X_tr, R_tr = train_targets(step // args.resample)
        for g in opt.param_groups:
            g["lr"] = args.lr * 0.5 * (1.0 + np.cos(np.pi * step / args.steps))
        pick = rng.choice(len(starts), args.batch)
        x = np.stack([X_tr[starts[i]:starts[i] + W] for i in pick]).transpose(0, 2, 1, 3).reshape(-1, W, X_tr.shape[-1])
        y = np.stack([R_tr[starts[i]:starts[i] + W] for i in pick]).transpose(0, 2, 1, 3).reshape(-1, W, 36)
        loss = ((net(torch.from_numpy(x)) - torch.from_numpy(y)) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 250 == 0 or step == args.steps:
            print(f"step {step}: train loss {loss.item():.4f}, val mean {val_mean():.3f} mm", flush=True)
    net.eval()
    out = {"levels": args.levels, "memory": not args.no_memory, "seed": args.seed, "steps": args.steps, "ema_s": list(ema),
           "receptive_field": 1 + (2 * (2 ** args.levels - 1) if not args.no_memory else 0)}
    for name in ("val", "test"):
        sp = splits[name]
        shapes, feats = cache[name]
        ec, e0 = errors(corrected(net, mlp, sp, shapes, feats), sp.shapes), errors(shapes, sp.shapes)
        out[name] = {"corrected_mean_mm": round(float(ec.mean()), 4), "corrected_p95_mm": round(float(np.percentile(ec, 95)), 3),
                     "mlp_mean_mm": round(float(e0.mean()), 4), "mlp_p95_mm": round(float(np.percentile(e0, 95)), 3)}
        print(f"{name}: corrected {ec.mean():.3f} / {np.percentile(ec, 95):.2f} mm, MLP {e0.mean():.3f} / "
              f"{np.percentile(e0, 95):.2f} mm (mean / p95)")
    if args.save is not None:
        from safetensors.torch import save_file

        args.save.parent.mkdir(parents=True, exist_ok=True)
        save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(args.save),
                  metadata={k: str(v) for k, v in out.items() if not isinstance(v, dict)})
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
