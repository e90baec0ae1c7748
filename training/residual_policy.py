"""The residual actor: rsl-rl's `MLPModel` with a tanh output and a zeroed last layer.

* Starts at zero: the last linear layer's weights and bias are 0, so the first policy's mean
  action is exactly 0 for every observation and the robot runs the base controller alone.
* Stays bounded: the mean action is tanh of the last layer, inside (-1, 1) per channel, i.e.
  within ``foot_offset_scale`` (m) and ``current_scale`` (A) of the base controller
  (`controllers.residual.residual_from_action`). Exploration samples around that mean may fall
  outside [-1, 1]; the env clips them and flags it (``Metrics/action_clipped``).

The exported ONNX graph (rsl-rl's exporter) is the normalizer, the layers and the Tanh, which the
NumPy runtime evaluates (`hexapod_mjx.runtime.policy`).
"""

from __future__ import annotations

import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP


class ResidualActor(MLPModel):
    """`MLPModel` (same arguments) whose MLP ends in tanh and whose last linear layer is zero."""

    def __init__(
        self, obs, obs_groups, obs_set, output_dim, hidden_dims=(128, 128), activation="elu", **kwargs
    ):
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, activation, **kwargs)
        out = self.distribution.input_dim if self.distribution is not None else output_dim
        self.mlp = MLP(self._get_latent_dim(), out, hidden_dims, activation, last_activation="tanh")
        last = [m for m in self.mlp if isinstance(m, torch.nn.Linear)][-1]
        torch.nn.init.zeros_(last.weight)
        torch.nn.init.zeros_(last.bias)
