"""FreqPolicy's masked autoencoder: the chunk's time steps as tokens → one latent ``z`` per token.

Shapes: ``B`` batch, ``N`` tokens (= horizon, one per time step, patch size 1), ``Da`` action
dimensions, ``To`` observation frames, ``F`` observation feature size, ``W`` token width.

Three (``To + 1``) buffer tokens lead the sequence: the ``To`` observation features, each through
one linear map ``F → W``, and a linear embedding of the cut-off ``c`` (a float, ``1 → W``). The
buffer is also every block's cross-attention context. The encoder sees the buffer and the
unmasked tokens only (MAE-style dropping); the decoder puts a learned mask token back at every
masked position. Blocks are diffusers' ``BasicTransformerBlock`` (self-attention, cross-attention,
GEGLU feed-forward, pre-LayerNorm), as in the authors' ``mae.py``.
"""

from __future__ import annotations

import torch
from diffusers.models.attention import BasicTransformerBlock
from torch import nn


def _blocks(width: int, heads: int, depth: int) -> nn.ModuleList:
    return nn.ModuleList([
        BasicTransformerBlock(width, heads, width // heads, dropout=0.0, cross_attention_dim=width,
                              activation_fn="geglu", attention_bias=True, upcast_attention=False)
        for _ in range(depth)])


class FreqMAE(nn.Module):
    """``(x (B, N, Da), obs (B, To, F), c (B,), mask (B, N) bool) -> z (B, N, W)``.

    ``mask[b, n]`` True = token ``n`` of row ``b`` is masked (its value in ``x`` is ignored).
    Every row must mask the same number of tokens (training draws one ratio per batch and the
    sampler one count per iteration, as the authors), so dropping keeps a rectangular batch.
    """

    def __init__(self, action_dim: int, horizon: int, obs_dim: int, n_obs_steps: int,
                 width: int = 512, heads: int = 8, encoder_depth: int = 4, decoder_depth: int = 4) -> None:
        super().__init__()
        self.horizon = horizon
        self.n_obs_steps = n_obs_steps
        self.buffer = n_obs_steps + 1
        """Buffer tokens: the To observation features and the cut-off."""
        self.width = width
        self.obs_proj = nn.Linear(obs_dim, width)
        self.cutoff_embed = nn.Linear(1, width)
        self.token_proj = nn.Linear(action_dim, width)
        self.token_ln = nn.LayerNorm(width, eps=1e-6)
        self.encoder_pos = nn.Parameter(torch.zeros(1, self.buffer + horizon, width))
        self.encoder_blocks = _blocks(width, heads, encoder_depth)
        self.encoder_norm = nn.LayerNorm(width, eps=1e-6)
        self.decoder_embed = nn.Linear(width, width)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, width))
        self.decoder_pos = nn.Parameter(torch.zeros(1, self.buffer + horizon, width))
        self.decoder_blocks = _blocks(width, heads, decoder_depth)
        self.decoder_norm = nn.LayerNorm(width, eps=1e-6)
        self.head_pos = nn.Parameter(torch.zeros(1, horizon, width))
        self._init_weights()

    def _init_weights(self) -> None:
        """The authors' initialisation: Xavier-uniform linears with zero bias, unit LayerNorms,
        N(0, 0.02²) position embeddings and mask token."""
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.LayerNorm) and m.weight is not None:
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        for p in (self.encoder_pos, self.decoder_pos, self.head_pos, self.mask_token):
            nn.init.normal_(p, std=0.02)

    def buffer_tokens(self, obs: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """``(B, To, F), (B,) -> (B, To + 1, W)``: the observation features and the cut-off embedding."""
        return torch.cat([self.obs_proj(obs), self.cutoff_embed(c.float()[:, None, None])], dim=1)

    def forward(self, x: torch.Tensor, obs: torch.Tensor, c: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        ctx = self.buffer_tokens(obs, c)
        keep = torch.cat([torch.ones(b, self.buffer, dtype=torch.bool, device=x.device), ~mask], dim=1)
        # encoder: buffer + unmasked tokens
        h = torch.cat([ctx, self.token_proj(x)], dim=1) + self.encoder_pos
        h = self.token_ln(h)
        h = h[keep].reshape(b, -1, self.width)
        for blk in self.encoder_blocks:
            h = blk(h, encoder_hidden_states=ctx)
        h = self.decoder_embed(self.encoder_norm(h))
        # decoder: the mask token back at every masked position
        full = self.mask_token.to(h.dtype).expand(b, self.buffer + n, self.width).clone()
        full[keep] = h.reshape(-1, self.width)
        h = full + self.decoder_pos
        for blk in self.decoder_blocks:
            h = blk(h, encoder_hidden_states=ctx)
        h = self.decoder_norm(h)[:, self.buffer:]
        return h + self.head_pos
