"""Shape recognition: each unit's 12 node positions (in its unit frame) from its thread readings.

Modules
-------
``recog.model``
    :class:`ModelConfig`, :class:`Normalizer`, :class:`ShapeLSTM` (one LSTM shared by all units),
    :class:`ShapeRecognizer` (streaming ``step`` / batched ``predict`` for a running robot), and the
    safe checkpoint format (:func:`save_model`, :func:`load_model`, :class:`ModelError`).
``recog.baselines``
    :class:`GeometricBaseline` (least squares on thread and strut lengths, no learning) and
    :class:`MLPBaseline` (memoryless network, same interface and checkpoints).
``recog.tcn``
    :class:`ShapeTCN` (dilated causal convolutions: the temporal-convolution memory ablation).
``recog.bench``
    Streaming step timing (``python -m recog.bench``).
``recog.default_model/``
    The shipped trained ShapeLSTM (:func:`load_default`; how it was made: ``docs/training.md``).
``recog.default_mlp/``
    The shipped MLP baseline trained on the same data (:func:`load_default_mlp`).

The model and its checkpoint format are described in ``docs/recognition.md``.  ``recog`` does not
import ``training``; ``mapping`` uses only the names exported here.
"""

import pathlib as _pathlib

from .baselines import GeometricBaseline, MLPBaseline, MLPRecognizer, length_jacobian
from .model import (FORMAT_NAME, FORMAT_VERSION, ModelConfig, ModelError, Normalizer, ShapeLSTM, ShapeModel,
                    ShapeRecognizer, load_model, save_model)
from .tcn import ShapeTCN

DEFAULT_MODEL_DIR = _pathlib.Path(__file__).resolve().parent / "default_model"
"""Directory of the shipped default model (``model.safetensors`` + ``model.json``)."""
DEFAULT_MLP_DIR = _pathlib.Path(__file__).resolve().parent / "default_mlp"
"""Directory of the shipped MLP baseline, trained on the same data as the default model
(``recog-eval`` compares against it unless told otherwise)."""


def resolve_model_dir(path=None) -> _pathlib.Path:
    """The model directory a user means: ``path`` itself (holding ``model.json``), ``path/model``
    (a training run), or the shipped :data:`DEFAULT_MODEL_DIR` for ``None``."""
    if path is None:
        return DEFAULT_MODEL_DIR
    p = _pathlib.Path(path)
    if (p / "model.json").is_file() or not (p / "model").is_dir():
        return p
    return p / "model"


def load_model_dir(path=None) -> tuple[ShapeModel, dict]:
    """:func:`load_model` of :func:`resolve_model_dir` ``(path)``: ``(model, meta)``; ModelError if unusable."""
    return load_model(resolve_model_dir(path))


def load_default() -> ShapeModel:
    """The shipped default shape model (a trained :class:`ShapeLSTM`), in eval mode, on the CPU.

    Returns
    -------
    ShapeModel
        Wrap it in :class:`ShapeRecognizer` for streaming use; its ``model.json`` (training run,
        data, metrics) is ``load_model(DEFAULT_MODEL_DIR)[1]``.

    Raises
    ------
    ModelError
        The shipped files are missing or corrupt.
    """
    return load_model(DEFAULT_MODEL_DIR)[0]


def load_default_mlp() -> ShapeModel:
    """The shipped MLP baseline (:data:`DEFAULT_MLP_DIR`), in eval mode, on the CPU; ModelError if unusable."""
    return load_model(DEFAULT_MLP_DIR)[0]


__all__ = [
    "DEFAULT_MLP_DIR", "load_default_mlp", "DEFAULT_MODEL_DIR", "FORMAT_NAME", "FORMAT_VERSION", "GeometricBaseline", "MLPBaseline", "MLPRecognizer",
    "ModelConfig", "ModelError", "Normalizer", "ShapeLSTM", "ShapeModel", "ShapeTCN", "ShapeRecognizer", "length_jacobian",
    "load_default", "load_model", "load_model_dir", "resolve_model_dir", "save_model",
]
