"""DiT-Policy's noise network: a diffusion transformer over the action chunk with adaLN-Zero.

The authors' variant (HenryWJL/fgo ``fgo/model/diffusion/transformer.py``, adapted from
unified-world-model), reimplemented from its facts; Dasari et al.'s original DiT-Policy is an
encoder–decoder and is not what the paper ran (docs/methods/dit.md):

* each action ``x_n (Da,)`` of the chunk ``(B, N, Da)`` becomes a token through
  ``Linear(Da, H) → Mish → Linear(H, D)`` with ``H = max(Da, D) · mlp_ratio``, plus a learned
  positional embedding ``(1, N, D)`` (normal, std 0.02);
* the condition ``c = [obs features of both steps (B, C), step embedding (B, E)]`` drives
  adaLN-Zero in every block: ``SiLU → Linear(C + E, 6D)`` gives shift/scale/gate for the
  self-attention and the MLP (GELU, ratio ``mlp_ratio``), on LayerNorms without affine;
* a final adaLN layer (``LayerNorm → modulate → Linear(D, D)``) and an MLP decoder
  ``Linear(D, H) → Mish → Linear(H, Da)`` give the output (``x̂0`` with ``prediction_type: sample``).

Zero initialisation (DiT): every block's modulation and the final layer's modulation and linear
start at zero, so a fresh block is the identity and a fresh network outputs 0.

ACG (action coherence guidance): in the "incoherent" pass the self-attention of the chosen blocks
is replaced by identity attention, each token attending only to itself, so the attention's
output is ``proj(V)`` (the authors' ``force_identity_attn``). Blocks are numbered from **1**, as
in the paper ("blocks 4, 5 and 6 of 12"; the authors' code lists the 0-based ``[3, 4, 5]``).
``incoherent_rows`` limits that to some rows of the batch, and ``pair=True`` returns both
predictions of a batch from one pass (2B rows from the first incoherent block on).
"""

from __future__ import annotations

from collections.abc import Collection

import torch
import torch.nn.functional as F
from torch import nn

from fgo_studio.networks.embeddings import ScalarEncoder


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """adaLN: ``x (B, N, D) · (1 + scale (B, D)) + shift (B, D)``."""
    return x * (1 + scale.unsqueeze(1)) + shift.unsqueeze(1)


class SelfAttention(nn.Module):
    """Multi-head self-attention over the N action tokens, with optional identity attention."""

    def __init__(self, dim: int, n_heads: int, qkv_bias: bool = True) -> None:
        super().__init__()
        if dim % n_heads:
            raise ValueError(f"width must be divisible by n_heads, got {dim=} {n_heads=}")
        self.n_heads = n_heads
        self.qkv = nn.Linear(dim, 3 * dim, bias=qkv_bias)
        """Fused q, k, v projections: rows ``[0, D)`` are q, ``[D, 2D)`` k, ``[2D, 3D)`` v."""
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, identity: torch.Tensor | bool = False) -> torch.Tensor:
        """``x (B, N, D) → (B, N, D)``.

        ``identity``: True replaces attention by identity for every row (output ``proj(V)``);
        a ``(B,)`` bool tensor does so for the rows where it is True only.
        """
        b, n, d = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.n_heads, d // self.n_heads).permute(2, 0, 3, 1, 4).unbind(0)
        if identity is True:
            y = v
        else:
            y = F.scaled_dot_product_attention(q, k, v)
            if isinstance(identity, torch.Tensor):
                y = torch.where(identity.view(b, 1, 1, 1), v, y)
        return self.proj(y.transpose(1, 2).reshape(b, n, d))


class DiTBlock(nn.Module):
    """One adaLN-Zero transformer block: gated self-attention, then a gated GELU MLP."""

    def __init__(self, dim: int, cond_dim: int, n_heads: int, mlp_ratio: float, qkv_bias: bool = True) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.attn = SelfAttention(dim, n_heads, qkv_bias)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(cond_dim, 6 * dim))

    def forward(self, x: torch.Tensor, cond: torch.Tensor, identity: torch.Tensor | bool = False) -> torch.Tensor:
        """``x (B, N, D)``, ``cond (B, C + E)`` → ``(B, N, D)``; ``identity`` as :meth:`SelfAttention.forward`."""
        shift_a, scale_a, gate_a, shift_m, scale_m, gate_m = self.adaLN_modulation(cond).chunk(6, dim=1)
        x = x + gate_a.unsqueeze(1) * self.attn(modulate(self.norm1(x), shift_a, scale_a), identity)
        return x + gate_m.unsqueeze(1) * self.mlp(modulate(self.norm2(x), shift_m, scale_m))


class FinalLayer(nn.Module):
    """adaLN final layer: ``LayerNorm → modulate(shift, scale) → Linear(D, D)``."""

    def __init__(self, dim: int, cond_dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.linear = nn.Linear(dim, dim)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(cond_dim, 2 * dim))

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        shift, scale = self.adaLN_modulation(cond).chunk(2, dim=1)
        return self.linear(modulate(self.norm(x), shift, scale))


class DiTNoiseNet(nn.Module):
    """The DiT-Policy noise network ``(x (B, N, Da), k (B,), cond (B, C)) → (B, N, Da)``.

    Args:
        input_dim: Da, the action size.
        horizon: N, the chunk length (size of the positional embedding).
        global_cond_dim: C, the observation feature of all ``n_obs_steps`` frames.
        width: D, the token width (paper 768).
        n_layers: blocks (paper 12).
        n_heads: attention heads (paper 12).
        mlp_ratio: MLP hidden size over D, also of the action encoder/decoder (paper 4).
        time_embed_dim: E, the diffusion-step embedding (paper 256).
    """

    def __init__(
        self,
        input_dim: int,
        horizon: int,
        global_cond_dim: int,
        width: int = 768,
        n_layers: int = 12,
        n_heads: int = 12,
        mlp_ratio: float = 4.0,
        time_embed_dim: int = 256,
        qkv_bias: bool = True,
    ) -> None:
        super().__init__()
        self.horizon = horizon
        self.n_layers = n_layers
        hidden = int(max(input_dim, width) * mlp_ratio)
        self.input_encoder = nn.Sequential(nn.Linear(input_dim, hidden), nn.Mish(), nn.Linear(hidden, width))
        self.output_decoder = nn.Sequential(nn.Linear(width, hidden), nn.Mish(), nn.Linear(hidden, input_dim))
        self.step_encoder = ScalarEncoder(time_embed_dim)
        """Sinusoid → Linear(E, 4E) → Mish → Linear(4E, E), as the authors' timestep encoder."""
        self.pos_embed = nn.Parameter(torch.zeros(1, horizon, width))
        cond_dim = global_cond_dim + time_embed_dim
        self.blocks = nn.ModuleList(DiTBlock(width, cond_dim, n_heads, mlp_ratio, qkv_bias) for _ in range(n_layers))
        self.head = FinalLayer(width, cond_dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """DiT initialisation: Linear weights N(0, 0.02²), biases 0, positional embedding
        N(0, 0.02²); every adaLN modulation and the final linear zero (adaLN-Zero)."""
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.normal_(m.weight, std=0.02)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        nn.init.normal_(self.pos_embed, std=0.02)
        for mod in [b.adaLN_modulation[-1] for b in self.blocks] + [self.head.adaLN_modulation[-1], self.head.linear]:
            nn.init.zeros_(mod.weight)
            nn.init.zeros_(mod.bias)

    def check_layers(self, layers: Collection[int]) -> frozenset[int]:
        """``layers`` as a frozenset of 1-based block numbers; ValueError outside ``[1, n_layers]``."""
        bad = sorted(int(i) for i in layers if not 1 <= int(i) <= self.n_layers)
        if bad:
            raise ValueError(f"incoherent layers are 1-based block numbers in [1, {self.n_layers}], got {bad}")
        return frozenset(int(i) for i in layers)

    def forward(
        self,
        x: torch.Tensor,
        k: torch.Tensor,
        cond: torch.Tensor,
        f: torch.Tensor | None = None,
        incoherent_layers: Collection[int] = frozenset(),
        incoherent_rows: torch.Tensor | None = None,
        pair: bool = False,
    ) -> torch.Tensor:
        """Network output ``(B, N, Da)`` (``(2B, N, Da)`` with ``pair``).

        Args:
            x: ``(B, N, Da)`` noisy chunk ``x_k`` in normalised units.
            k: ``(B,)`` integer diffusion steps (a 0-d tensor is broadcast).
            cond: ``(B, C)`` observation feature.
            f: the cut-off of methods that use one; DiT-Policy has none, so it must be None.
            incoherent_layers: 1-based blocks whose self-attention is identity (ACG's incoherent
                pass); empty = the plain network.
            incoherent_rows: optional ``(B,)`` bool: only these rows take identity attention
                (None = every row), so one pass computes coherent and incoherent rows together.
            pair: ACG's two predictions from one pass: rows ``[0, B)`` of the output are the
                coherent (plain) and rows ``[B, 2B)`` the incoherent prediction of the same inputs.
                The blocks before the first of ``incoherent_layers`` compute the same for both, so
                they run once on B rows; the batch doubles there (same values as two passes).
        """
        if f is not None:
            raise ValueError("DiTNoiseNet has no cut-off input; f must be None")
        layers = self.check_layers(incoherent_layers) if incoherent_layers else frozenset()
        if k.ndim == 0:
            k = k.expand(x.shape[0])
        if pair and incoherent_rows is not None:
            raise ValueError("pair=True sets the incoherent rows itself (the second half); pass no incoherent_rows")
        identity: torch.Tensor | bool = True if incoherent_rows is None else incoherent_rows.to(x.device, torch.bool)
        split = min(layers) if (pair and layers) else self.n_layers + 1  # the first block where the rows double
        c = torch.cat([cond, self.step_encoder(k)], dim=-1)
        h = self.input_encoder(x) + self.pos_embed
        for i, block in enumerate(self.blocks, start=1):
            if i == split:
                b = h.shape[0]
                h, c = torch.cat([h, h]), torch.cat([c, c])
                identity = torch.arange(2 * b, device=h.device) >= b
            h = block(h, c, identity if i in layers else False)
        out = self.output_decoder(self.head(h, c))
        return torch.cat([out, out]) if pair and not layers else out
