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
``recog.bench``
    Streaming step timing (``python -m recog.bench``).

The model and its checkpoint format are described in ``docs/recognition.md``.  ``recog`` does not
import ``training``; ``mapping`` uses only the names exported here.
"""

from .baselines import GeometricBaseline, MLPBaseline, MLPRecognizer, length_jacobian
from .model import (FORMAT_NAME, FORMAT_VERSION, ModelConfig, ModelError, Normalizer, ShapeLSTM, ShapeModel,
                    ShapeRecognizer, load_model, save_model)

__all__ = [
    "FORMAT_NAME", "FORMAT_VERSION", "GeometricBaseline", "MLPBaseline", "MLPRecognizer", "ModelConfig",
    "ModelError", "Normalizer", "ShapeLSTM", "ShapeModel", "ShapeRecognizer", "length_jacobian", "load_model",
    "save_model",
]
