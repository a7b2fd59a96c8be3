"""Training checkpoints: everything needed to resume a run bit for bit, in a safe format.

A checkpoint is two files in ``RUN/checkpoints/``::

    ckpt_0000400.safetensors   tensors: model weights + normaliser ("model.*"), AdamW moments
                               ("optim.<param>.<key>"), torch RNG states ("rng.torch.<rank>",
                               "rng.cuda.<rank>.<device>")
    ckpt_0000400.json          the rest: step, schedule position, best val loss and step, early-stopping
                               counter, sampler position, loss accumulators, python and numpy RNG
                               states, optimiser hyper-parameters, the resolved config, the data
                               fingerprint, and the sha256 of the .safetensors file

Both are written atomically (temporary file, then ``os.replace``), tensors first; the JSON is the
commit record, so a checkpoint whose JSON exists is complete, and a torn or edited tensor file is
caught by its checksum.  Nothing is pickled and nothing is unpickled.  The newest ``keep`` checkpoints
are kept.  Every problem reading one raises :class:`CheckpointError` (a :class:`recog.ModelError`)
with a one-line message naming the file.
"""

from __future__ import annotations

import hashlib
import json
import logging
import pathlib
import re
from typing import Any

import torch

from recog import ModelError
from simdata.io import one_line, read_verified, write_bytes_atomic
from recog.model import read_json

log = logging.getLogger(__name__)

FORMAT_NAME = "tensegrity-train-checkpoint"
FORMAT_VERSION = 1
CKPT_DIR = "checkpoints"
_NAME = re.compile(r"^ckpt_(\d{7})\.json$")


class CheckpointError(ModelError):
    """A training checkpoint is missing, corrupt, or does not belong to this run (one line)."""


# ----------------------------------------------------------------------- optimiser state <-> flat
def flatten_optimizer(state: dict) -> tuple[dict[str, torch.Tensor], dict]:
    """Split ``optimizer.state_dict()`` into tensors and a JSON-ready rest.

    Returns
    -------
    tensors : dict
        ``"optim.<param id>.<key>"`` -> tensor.
    rest : dict
        ``{"param_groups": [...], "scalars": {"<param id>": {key: value}}}``.
    """
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict] = {}
    for pid, entry in state["state"].items():
        for key, value in entry.items():
            if torch.is_tensor(value):
                tensors[f"optim.{pid}.{key}"] = value.detach().cpu().contiguous().clone()
            else:
                scalars.setdefault(str(pid), {})[key] = value
    groups = []
    for g in state["param_groups"]:
        groups.append({k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()})
    return tensors, {"param_groups": groups, "scalars": scalars}


def unflatten_optimizer(tensors: dict[str, torch.Tensor], rest: dict) -> dict:
    """Inverse of :func:`flatten_optimizer` (a dict for ``optimizer.load_state_dict``)."""
    state: dict[int, dict] = {}
    for name, t in tensors.items():
        if not name.startswith("optim."):
            continue
        _, pid, key = name.split(".", 2)
        state.setdefault(int(pid), {})[key] = t
    for pid, entry in rest.get("scalars", {}).items():
        state.setdefault(int(pid), {}).update(entry)
    groups = []
    for g in rest["param_groups"]:
        g = dict(g)
        if "betas" in g:
            g["betas"] = tuple(g["betas"])
        groups.append(g)
    return {"state": state, "param_groups": groups}


# ------------------------------------------------------------------------------------ files
def checkpoint_paths(run_dir, step: int) -> tuple[pathlib.Path, pathlib.Path]:
    """``(tensors, json)`` paths of the checkpoint at ``step``."""
    d = pathlib.Path(run_dir) / CKPT_DIR
    return d / f"ckpt_{step:07d}.safetensors", d / f"ckpt_{step:07d}.json"


def list_checkpoints(run_dir) -> list[int]:
    """Steps of the committed checkpoints (those with a JSON record), ascending."""
    d = pathlib.Path(run_dir) / CKPT_DIR
    if not d.is_dir():
        return []
    return sorted(int(m.group(1)) for p in d.iterdir() if (m := _NAME.match(p.name)))


def save_checkpoint(run_dir, step: int, tensors: dict[str, torch.Tensor], meta: dict, keep: int = 2) -> pathlib.Path:
    """Write the checkpoint of ``step`` and delete all but the newest ``keep``.

    Parameters
    ----------
    run_dir : path
    step : int
    tensors : dict of str -> tensor
        Saved as float32/int/uint8 as given (CPU, contiguous copies).
    meta : dict
        JSON-serialisable rest of the state.
    keep : int
        Checkpoints kept (>= 1).

    Returns
    -------
    pathlib.Path
        The JSON record.
    """
    from safetensors.torch import save as st_save

    t_path, j_path = checkpoint_paths(run_dir, step)
    t_path.parent.mkdir(parents=True, exist_ok=True)
    blob = st_save({k: v.detach().cpu().contiguous() for k, v in tensors.items()},
                   metadata={"format": FORMAT_NAME, "format_version": str(FORMAT_VERSION), "step": str(step)})
    doc = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "step": int(step),
           "tensors_file": t_path.name, "tensors_sha256": hashlib.sha256(blob).hexdigest(), **meta}
    text = json.dumps(doc, indent=1, allow_nan=False)
    write_bytes_atomic(t_path, blob, fsync=True)
    write_bytes_atomic(j_path, text.encode(), fsync=True)
    for old in list_checkpoints(run_dir)[:-max(1, keep)]:
        for p in checkpoint_paths(run_dir, old):
            p.unlink(missing_ok=True)
    log.debug("checkpoint step %d written to %s", step, j_path)
    return j_path


def load_checkpoint(run_dir, step: int | None = None) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Read a checkpoint (default: the newest) and check it.

    Returns
    -------
    tensors : dict of str -> tensor
    meta : dict
        The parsed JSON record.

    Raises
    ------
    CheckpointError
        No checkpoint, unreadable/invalid JSON, wrong format or version, missing tensor file,
        checksum mismatch, unreadable safetensors.
    """
    from safetensors.torch import load as st_load

    run_dir = pathlib.Path(run_dir)
    steps = list_checkpoints(run_dir)
    if step is None:
        if not steps:
            raise CheckpointError(f"{run_dir / CKPT_DIR}: no checkpoint to resume from")
        step = steps[-1]
    t_path, j_path = checkpoint_paths(run_dir, step)
    meta = read_json(j_path, CheckpointError)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise CheckpointError(f"{j_path}: format {got!r}, expected {FORMAT_NAME!r}")
    if meta.get("format_version") != FORMAT_VERSION or isinstance(meta.get("format_version"), bool):
        raise CheckpointError(f"{j_path}: format_version {meta.get('format_version')!r} is not supported "
                              f"(this code reads {FORMAT_VERSION})")
    if meta.get("step") != step:
        raise CheckpointError(f"{j_path}: records step {meta.get('step')!r}, its name says {step}")
    blob = read_verified(t_path, str(meta.get("tensors_sha256")), CheckpointError, f"tensors {j_path.name}")
    try:
        tensors = st_load(blob)
    except Exception as exc:  # safetensors raises its own error types
        raise CheckpointError(f"{t_path}: not a readable safetensors file ({one_line(exc)})") from None
    return tensors, meta


__all__ = ["CheckpointError", "FORMAT_NAME", "FORMAT_VERSION", "CKPT_DIR", "checkpoint_paths", "list_checkpoints",
           "save_checkpoint", "load_checkpoint", "flatten_optimizer", "unflatten_optimizer"]
