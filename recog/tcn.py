"""A temporal convolutional shape model: the memory ablation beside the LSTM (issue 13).

:class:`ShapeTCN` sees a fixed window of the past, as the window-MLP does, but through a stack of
dilated causal convolutions (Bai et al. 2018, "An empirical evaluation of generic convolutional
and recurrent networks for sequence modeling"): ``levels`` residual blocks of kernel 3 and
dilation 1, 2, 4, ... give a receptive field of ``1 + 2 (2**levels - 1)`` frames (5 levels: 63
frames, 1.26 s at 50 Hz) at a cost per frame that grows with the depth, not with the window.
Same inputs, normaliser, heads and checkpoints as the other :class:`recog.model.ShapeModel` kinds
(weights shared by all units).
"""

from __future__ import annotations

import torch
from torch import nn

from .model import ModelConfig, N_OUTPUTS, Normalizer, ShapeModel, _seeded

KERNEL = 3
"""Taps of every causal convolution."""


class CausalBlock(nn.Module):
    """x + pointwise(GELU(causal dilated conv(GELU(x)))): one residual level."""

    def __init__(self, width: int, dilation: int, dropout: float):
        super().__init__()
        self.dilation = dilation
        self.conv = nn.Conv1d(width, width, KERNEL, dilation=dilation)
        self.mix = nn.Conv1d(width, width, 1)
        self.act = nn.GELU()
        self.drop = nn.Dropout(dropout)

    @property
    def past(self) -> int:
        """Frames of this level's input the next output needs before the current one."""
        return (KERNEL - 1) * self.dilation

    def forward(self, x: torch.Tensor, past: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """``x`` (N, H, T) and the level's last ``past`` input frames (N, H, past) -> (N, H, T), new past."""
        if past is None:  # a fresh sequence: as if the first frame had lasted forever
            past = x[:, :, :1].expand(-1, -1, self.past)
        full = torch.cat([past, x], dim=2)
        y = self.mix(self.act(self.conv(self.act(full))))
        return x + self.drop(y), full[:, :, -self.past:].detach()


class ShapeTCN(ShapeModel):
    """Causal dilated convolutions over each unit's input history, a linear head to its 12 nodes.

    ``config.hidden_size`` is the channel width, ``config.levels`` (>= 1) the residual blocks.
    The state carried between calls is, per level, the last ``2 * dilation`` frames of that
    level's input, so streaming one frame at a time gives the same shapes as one call over the
    whole sequence (the TCN analogue of the LSTM's ``(h, c)``).  ``seed`` as for
    :class:`recog.model.ShapeLSTM`.
    """

    kind = "tcn"

    def __init__(self, config: ModelConfig | None = None, normalizer: Normalizer | None = None,
                 seed: int | None = 0):
        super().__init__(config, normalizer)
        c = self.config
        if c.levels < 1:
            raise ValueError("ModelConfig.levels must be >= 1 for the TCN")
        if c.history != 1 or c.encoder:
            raise ValueError("ModelConfig.history and encoder are for the MLP and the LSTM; the TCN has levels")
        with _seeded(seed):
            self.inp = nn.Linear(c.n_inputs, c.hidden_size)
            self.blocks = nn.ModuleList(CausalBlock(c.hidden_size, 2 ** i, c.dropout) for i in range(c.levels))
            self.out_act = nn.GELU()
            self.drop = nn.Dropout(c.dropout)
            self.head = nn.Linear(c.hidden_size, N_OUTPUTS)
            self._make_sigma_head(c.hidden_size)

    @property
    def receptive_field(self) -> int:
        """Frames one output depends on (the current one included)."""
        return 1 + sum(b.past for b in self.blocks)

    def trunk(self, readings, valves, state=None):
        """Convolutional features of every unit at every step.

        Parameters
        ----------
        readings : (B, T, U, 24) tensor, m
        valves : (B, T, U, 2) tensor
        state : list of (B * U, hidden_size, 2 * dilation) tensors, optional
            Per level, its last input frames from the previous call (row ``b * U + u``); None
            starts afresh.

        Returns
        -------
        y : (B, T, U, hidden_size) tensor
        state : list of (B * U, hidden_size, 2 * dilation) tensors
        """
        x = self.inp(self.features(readings, valves))
        B, T, U, H = x.shape
        h = x.permute(0, 2, 3, 1).reshape(B * U, H, T)
        new_state = []
        for i, block in enumerate(self.blocks):
            h, past = block(h, None if state is None else state[i])
            new_state.append(past)
        y = self.out_act(h).reshape(B, U, H, T).permute(0, 3, 1, 2)
        return y, new_state


__all__ = ["ShapeTCN", "CausalBlock", "KERNEL"]
