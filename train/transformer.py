"""DETR-style transformer encoder/decoder (as ACT), batch-first, on fused scaled-dot-product attention.

Positions are added to queries and keys at every layer (not to values), as DETR/ACT.
Post-norm by default (ACT's ``pre_norm=False``); the decoder ends with a LayerNorm. Only
matmul/softmax-level ops (``F.scaled_dot_product_attention``), so the graph exports to
ONNX opset 17.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["Attention", "TransformerDecoder", "TransformerEncoder"]


class Attention(nn.Module):
    """Multi-head attention ``softmax(Q Kᵀ / √d_h) V`` with an optional key mask.

    Args (forward):
        query (B, Sq, D), key (B, Sk, D), value (B, Sk, D).
        key_keep: (B, Sk) bool, True where the key may be attended (None = all).
    """

    def __init__(self, d_model: int, n_heads: int, dropout: float):
        super().__init__()
        self.n_heads, self.dropout = n_heads, dropout
        self.q_proj = nn.Linear(d_model, d_model)
        self.k_proj = nn.Linear(d_model, d_model)
        self.v_proj = nn.Linear(d_model, d_model)
        self.out_proj = nn.Linear(d_model, d_model)

    def _heads(self, x: torch.Tensor) -> torch.Tensor:
        b, s, d = x.shape
        return x.view(b, s, self.n_heads, d // self.n_heads).transpose(1, 2)  # (B, h, S, d_h)

    def forward(self, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor,
                key_keep: torch.Tensor | None = None) -> torch.Tensor:
        q, k, v = self._heads(self.q_proj(query)), self._heads(self.k_proj(key)), self._heads(self.v_proj(value))
        mask = None if key_keep is None else key_keep[:, None, None, :]  # (B, 1, 1, Sk)
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask,
                                             dropout_p=self.dropout if self.training else 0.0)
        b, h, s, dh = out.shape
        return self.out_proj(out.transpose(1, 2).reshape(b, s, h * dh))


class FeedForward(nn.Module):
    """``linear2(dropout(relu(linear1(x))))``."""

    def __init__(self, d_model: int, dim_feedforward: int, dropout: float):
        super().__init__()
        self.linear1 = nn.Linear(d_model, dim_feedforward)
        self.linear2 = nn.Linear(dim_feedforward, d_model)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear2(self.dropout(F.relu(self.linear1(x))))


class EncoderLayer(nn.Module):
    """Self-attention + feed-forward, each with residual, dropout and LayerNorm."""

    def __init__(self, d_model: int, n_heads: int, dim_feedforward: int, dropout: float, pre_norm: bool):
        super().__init__()
        self.self_attn = Attention(d_model, n_heads, dropout)
        self.ff = FeedForward(d_model, dim_feedforward, dropout)
        self.norm1, self.norm2 = nn.LayerNorm(d_model), nn.LayerNorm(d_model)
        self.dropout1, self.dropout2 = nn.Dropout(dropout), nn.Dropout(dropout)
        self.pre_norm = pre_norm

    def forward(self, x: torch.Tensor, pos: torch.Tensor, key_keep: torch.Tensor | None = None,
                n_out: int | None = None) -> torch.Tensor:
        """``x (B, S, D)`` -> ``(B, S, D)``, or only the first ``n_out`` tokens ``(B, n_out, D)``.

        Every token's output depends on all keys but only on its own query row, and the
        norms, feed-forward and dropout act per token; so computing the first ``n_out`` rows
        alone gives exactly those rows of the full layer, at ``n_out / S`` of its query-side
        cost (the key/value projections still see all ``S`` tokens).
        """
        q = x if n_out is None else x[:, :n_out]
        q_pos = pos if n_out is None else pos[:, :n_out]
        if self.pre_norm:
            h = self.norm1(x)
            hq = h if n_out is None else h[:, :n_out]
            q = q + self.dropout1(self.self_attn(hq + q_pos, h + pos, h, key_keep))
            return q + self.dropout2(self.ff(self.norm2(q)))
        q = self.norm1(q + self.dropout1(self.self_attn(q + q_pos, x + pos, x, key_keep)))
        return self.norm2(q + self.dropout2(self.ff(q)))


class DecoderLayer(nn.Module):
    """Self-attention over the queries, cross-attention to the encoder memory, feed-forward."""

    def __init__(self, d_model: int, n_heads: int, dim_feedforward: int, dropout: float, pre_norm: bool):
        super().__init__()
        self.self_attn = Attention(d_model, n_heads, dropout)
        self.cross_attn = Attention(d_model, n_heads, dropout)
        self.ff = FeedForward(d_model, dim_feedforward, dropout)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(d_model), nn.LayerNorm(d_model), nn.LayerNorm(d_model)
        self.dropout1, self.dropout2, self.dropout3 = nn.Dropout(dropout), nn.Dropout(dropout), nn.Dropout(dropout)
        self.pre_norm = pre_norm

    def forward(self, x: torch.Tensor, memory: torch.Tensor, memory_pos: torch.Tensor,
                query_pos: torch.Tensor) -> torch.Tensor:
        if self.pre_norm:
            h = self.norm1(x)
            x = x + self.dropout1(self.self_attn(h + query_pos, h + query_pos, h))
            h = self.norm2(x)
            x = x + self.dropout2(self.cross_attn(h + query_pos, memory + memory_pos, memory))
            return x + self.dropout3(self.ff(self.norm3(x)))
        x = self.norm1(x + self.dropout1(self.self_attn(x + query_pos, x + query_pos, x)))
        x = self.norm2(x + self.dropout2(self.cross_attn(x + query_pos, memory + memory_pos, memory)))
        return self.norm3(x + self.dropout3(self.ff(x)))


def _xavier(module: nn.Module) -> None:
    for p in module.parameters():
        if p.dim() > 1:
            nn.init.xavier_uniform_(p)


class TransformerEncoder(nn.Module):
    """``n_layers`` encoder layers; a final LayerNorm only in pre-norm mode (DETR)."""

    def __init__(self, n_layers: int, d_model: int, n_heads: int, dim_feedforward: int, dropout: float,
                 pre_norm: bool):
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayer(d_model, n_heads, dim_feedforward, dropout, pre_norm)
                                    for _ in range(n_layers))
        self.norm = nn.LayerNorm(d_model) if pre_norm else nn.Identity()
        _xavier(self)

    def forward(self, x: torch.Tensor, pos: torch.Tensor, key_keep: torch.Tensor | None = None,
                n_out: int | None = None) -> torch.Tensor:
        """``x (B, S, D)``, ``pos (1 or B, S, D)`` -> ``(B, S, D)``.

        ``n_out``: return only the first ``n_out`` tokens ``(B, n_out, D)``; the last layer
        then computes only those rows (exact: :meth:`EncoderLayer.forward`). The CVAE
        encoder reads only its CLS token, so it asks for one.
        """
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x, pos, key_keep, n_out if i == last else None)
        return self.norm(x)


class TransformerDecoder(nn.Module):
    """``n_layers`` decoder layers and a final LayerNorm (DETR)."""

    def __init__(self, n_layers: int, d_model: int, n_heads: int, dim_feedforward: int, dropout: float,
                 pre_norm: bool):
        super().__init__()
        self.layers = nn.ModuleList(DecoderLayer(d_model, n_heads, dim_feedforward, dropout, pre_norm)
                                    for _ in range(n_layers))
        self.norm = nn.LayerNorm(d_model)
        _xavier(self)

    def forward(self, x: torch.Tensor, memory: torch.Tensor, memory_pos: torch.Tensor,
                query_pos: torch.Tensor) -> torch.Tensor:
        """``x (B, k, D)`` queries, ``memory (B, S, D)`` -> ``(B, k, D)``."""
        for layer in self.layers:
            x = layer(x, memory, memory_pos, query_pos)
        return self.norm(x)
