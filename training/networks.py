"""rsl-rl model classes of the paper's actors and critic.

Both actors read proprioception (1-D observation groups, ``(B, n)``) and the depth image
(a 2-D group, ``(B, 1, 26, 30)``):

* :class:`DepthMLPModel` -- the paper's MLP actor ``[1024, 512, 256, 128]`` on proprioception
  concatenated with the flattened depth image; also the critic (1-D privileged groups plus the
  noise-free depth image).
* :class:`CrossAttentionModel` -- paper Table II: Conv2D x2 ``[32, 64]``, 5x5, stride 2, zero
  padding -> ``(64, 7, 8)`` -> 56 tokens -> Linear 64 -> 64 as keys/values; proprioception MLP
  ``n_prop -> 64 -> 64`` (ELU) as the query; MHA ``d = 64, h = 4`` + LayerNorm; head on
  ``concat(query, attended) = 128 -> 256 -> 128 -> n_a`` (ELU).

They subclass :class:`rsl_rl.models.MLPModel` (rsl-rl-lib 5.x), so PPO, storage, the
distribution, normalisation and checkpointing work unchanged; rsl-rl finds them through
``class_name: "training.networks:DepthMLPModel"``. ONNX export goes through
:mod:`training.export`, whose wrappers take ``(proprio, depth)`` as two inputs.
"""

from __future__ import annotations

import math

import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import HiddenState
from rsl_rl.utils import resolve_nn_activation
from tensordict import TensorDict
from torch import nn

from torchref.exceptions import ConfigError, ShapeError


def _split_groups(obs: TensorDict, groups: list[str]) -> tuple[list[str], int, list[str], list]:
    """Split observation groups into 1-D ``(B, n)`` and image ``(B, C, H, W)`` groups."""
    g1, n1, g2, shapes = [], 0, [], []
    for g in groups:
        x = obs[g]
        if x.dim() == 2:
            g1.append(g)
            n1 += int(x.shape[-1])
        elif x.dim() == 4:
            g2.append(g)
            shapes.append(tuple(int(s) for s in x.shape[1:]))
        else:
            raise ShapeError(
                f"observation group {g!r} must be (B, n) or (B, C, H, W), got {tuple(x.shape)}"
            )
    return g1, n1, g2, shapes


class DepthMLPModel(MLPModel):
    """MLP on the 1-D groups concatenated with every image group flattened.

    Args:
        obs: Example observations (for the group sizes).
        obs_groups: Observation sets to group lists (rsl-rl's ``obs_groups``).
        obs_set: ``"actor"`` or ``"critic"``.
        output_dim: Number of outputs (actions, or 1 for the critic).
        hidden_dims: Hidden layer sizes (the paper's actor: ``[1024, 512, 256, 128]``).
        activation: Activation name (rsl-rl names).
        obs_normalization: Running mean/std normalisation of the concatenated input.
        distribution_cfg: rsl-rl distribution config (actor) or None (critic).
    """

    def _get_obs_dim(self, obs, obs_groups, obs_set):
        g1, n1, g2, shapes = _split_groups(obs, list(obs_groups[obs_set]))
        self.image_groups = g2
        self.image_shapes = shapes
        self.proprio_dim = n1
        return g1, n1 + sum(math.prod(s) for s in shapes)

    def _concat(self, obs: TensorDict) -> torch.Tensor:
        parts = [obs[g] for g in self.obs_groups] + [obs[g].flatten(1) for g in self.image_groups]
        return torch.cat(parts, dim=-1)

    def get_latent(
        self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: HiddenState = None
    ) -> torch.Tensor:
        return self.obs_normalizer(self._concat(obs))

    def update_normalization(self, obs: TensorDict) -> None:
        if self.obs_normalization:
            self.obs_normalizer.update(self._concat(obs))

    def forward_tensors(self, proprio: torch.Tensor, *images: torch.Tensor) -> torch.Tensor:
        """Deterministic output from pre-concatenated 1-D inputs and the images (for export).

        Args:
            proprio: The 1-D groups concatenated in ``obs_groups`` order. Shape: (B, n_prop).
            images: One tensor per image group. Shape: (B, C, H, W).
        """
        x = torch.cat([proprio, *(im.flatten(1) for im in images)], dim=-1)
        out = self.mlp(self.obs_normalizer(x))
        return self.distribution.deterministic_output(out) if self.distribution else out


class CrossAttentionModel(MLPModel):
    """The paper's cross-attention actor (Table II), as an rsl-rl model.

    Keys and values are the 56 spatial tokens of a two-layer CNN on the depth image; the query is
    a proprioception embedding. Without a position code the attention would be invariant to
    where in the image a feature lies, so a learned per-token embedding is added to the keys
    (``positional_embedding``; Table II lists layers only).

    Args:
        obs: Example observations; exactly one image group ``(B, 1, H, W)``.
        obs_groups: Observation sets to group lists.
        obs_set: Observation set (``"actor"``).
        output_dim: Number of actions n_a.
        hidden_dims: Head hidden sizes after the 128-wide fusion (paper: ``[256, 128]``).
        activation: Activation name (paper: ELU).
        obs_normalization: Normalise the proprioception (the depth image is already scaled).
        distribution_cfg: rsl-rl distribution config.
        conv_channels: CNN channels (paper: ``[32, 64]``).
        kernel_size: CNN kernel (paper: 5); stride 2, zero padding ``kernel_size // 2``.
        embed_dim: Token, query and attention width d (paper: 64).
        num_heads: Attention heads h (paper: 4).
        positional_embedding: Add a learned embedding per spatial token.
    """

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (256, 128),
        activation: str = "elu",
        obs_normalization: bool = False,
        distribution_cfg: dict | None = None,
        conv_channels: tuple[int, ...] | list[int] = (32, 64),
        kernel_size: int = 5,
        embed_dim: int = 64,
        num_heads: int = 4,
        positional_embedding: bool = True,
    ) -> None:
        if embed_dim % num_heads:
            raise ConfigError(f"embed_dim {embed_dim} must be divisible by num_heads {num_heads}")
        self._embed_dim = embed_dim
        super().__init__(
            obs,
            obs_groups,
            obs_set,
            output_dim,
            hidden_dims,
            activation,
            obs_normalization,
            distribution_cfg,
        )
        if len(self.image_groups) != 1 or self.image_shapes[0][0] != 1:
            raise ShapeError(
                f"CrossAttentionModel needs exactly one (B, 1, H, W) image group, got "
                f"{dict(zip(self.image_groups, self.image_shapes))}"
            )
        if self.proprio_dim == 0:
            raise ShapeError("CrossAttentionModel needs at least one 1-D observation group")
        act = resolve_nn_activation(activation)
        layers: list[nn.Module] = []
        c_in = 1
        pad = kernel_size // 2
        for c in conv_channels:
            layers += [nn.Conv2d(c_in, c, kernel_size, stride=2, padding=pad), act]
            c_in = c
        self.cnn = nn.Sequential(*layers)
        with torch.no_grad():
            fmap = self.cnn(torch.zeros(1, *self.image_shapes[0]))
        self.feature_shape = tuple(int(s) for s in fmap.shape[1:])
        num_tokens = self.feature_shape[1] * self.feature_shape[2]
        self.token_proj = nn.Linear(c_in, embed_dim)
        self.pos_embed = (
            nn.Parameter(torch.zeros(1, num_tokens, embed_dim)) if positional_embedding else None
        )
        self.query_mlp = nn.Sequential(
            nn.Linear(self.proprio_dim, embed_dim), act, nn.Linear(embed_dim, embed_dim), act
        )
        self.attn = nn.MultiheadAttention(embed_dim, num_heads, batch_first=True)
        self.norm = nn.LayerNorm(embed_dim)

    def _get_obs_dim(self, obs, obs_groups, obs_set):
        g1, n1, g2, shapes = _split_groups(obs, list(obs_groups[obs_set]))
        self.image_groups = g2
        self.image_shapes = shapes
        self.proprio_dim = n1
        return g1, n1

    def _get_latent_dim(self) -> int:
        return 2 * self._embed_dim

    def fuse(self, proprio: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """The 128-wide fusion ``concat(query, LN(MHA(query, tokens, tokens)))``.

        Args:
            proprio: Concatenated 1-D groups (before normalisation). Shape: (B, n_prop).
            depth: Depth image. Shape: (B, 1, H, W).

        Returns:
            Fused latent. Shape: (B, 2 * embed_dim).
        """
        q = self.query_mlp(self.obs_normalizer(proprio))[:, None]  # (B, 1, d)
        tokens = self.token_proj(self.cnn(depth).flatten(2).transpose(1, 2))  # (B, 56, d)
        if self.pos_embed is not None:
            tokens = tokens + self.pos_embed
        att, _ = self.attn(q, tokens, tokens, need_weights=False)
        return torch.cat([q[:, 0], self.norm(att[:, 0])], dim=-1)

    def get_latent(
        self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: HiddenState = None
    ) -> torch.Tensor:
        proprio = torch.cat([obs[g] for g in self.obs_groups], dim=-1)
        return self.fuse(proprio, obs[self.image_groups[0]])

    def update_normalization(self, obs: TensorDict) -> None:
        if self.obs_normalization:
            self.obs_normalizer.update(torch.cat([obs[g] for g in self.obs_groups], dim=-1))

    def forward_tensors(self, proprio: torch.Tensor, *images: torch.Tensor) -> torch.Tensor:
        """Deterministic actions from ``(proprio, depth)`` tensors (for export).

        Args:
            proprio: Concatenated 1-D groups. Shape: (B, n_prop).
            images: The depth image. Shape: (B, 1, H, W).
        """
        out = self.mlp(self.fuse(proprio, images[0]))
        return self.distribution.deterministic_output(out) if self.distribution else out
