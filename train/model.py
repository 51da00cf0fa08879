"""ViTacACT: the ACT policy with separate camera/tactile backbones and the completion head (paper IV-C).

Structure (ACT, Zhao et al. 2023, with the paper's changes):

- CVAE encoder ``q_φ(z | a_{t:t+k}, ō_t)`` (eq. 3) over ``[CLS, state, a_t … a_{t+k-1}]``
  with fixed 1D sinusoidal positions; padded actions are masked out of attention. Its CLS
  output gives ``μ, log σ²`` of the style latent ``z`` (32-d). Used in training only:
  at inference ``z = 0``.
- Observation encoder over ``[z, state, top tokens, tactile tokens]``: each camera has its
  **own** ResNet18 (layer-4 features), a 1×1 projection to ``d_model``, 2D sinusoidal
  positions plus a learned *modality embedding* (``modality.top``/``modality.tactile``)
  so the transformer knows which sensor a token came from.
- Decoder with ``k`` learned query positions; an action head ``(B, k, 16)`` and the
  completion head ``Î_{t:t+k} = sigmoid(linear(h)) ∈ [0, 1]`` ``(B, k)`` (eq. 10).

Everything is in *normalised* space (state and actions by :mod:`.normalisation`; images
float ``(B, 3, H, W)``, ImageNet-normalised RGB). The raw-unit wrapper lives in export.

Inference entry point (what export traces)::

    actions_hat, completion_hat = model(state_norm, top, tactile)
    # state_norm (B, 16); top (B, 3, H_top, W_top); tactile (B, 3, H_tac, W_tac)
    # (with top_start_frame, top is (B, 3, H_top, 2·W_top): the run's first frame on the right)
    # -> actions_hat (B, k, 16) normalised; completion_hat (B, k) in [0, 1],
    #    or None when the policy has no completion head (Table I "w/o Task Loss").

An ablated camera's argument is accepted and never read (no backbone exists for it).
Training: ``model(state, top, tactile, actions=..., action_is_pad=...)`` returns a
:class:`PolicyPrediction` with ``μ`` and ``log σ²`` too, ``z`` sampled by reparameterisation.
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from vitac.runtime.errors import InputError, describe_array
from vitac.train.configuration import PolicyConfig
from vitac.train.positional import sinusoidal_1d, sinusoidal_2d
from vitac.train.resnet import ResNet18
from vitac.train.transformer import TransformerDecoder, TransformerEncoder

__all__ = ["PolicyPrediction", "ViTacACT"]


class PolicyPrediction(NamedTuple):
    """Training-mode output.

    Attributes:
        actions_hat: (B, k, action_dim) normalised actions.
        completion_hat: (B, k) in [0, 1], or None without the completion head.
        mu, log_sigma_x2: (B, latent_dim) CVAE posterior parameters, or None without the CVAE.
    """

    actions_hat: torch.Tensor
    completion_hat: torch.Tensor | None
    mu: torch.Tensor | None
    log_sigma_x2: torch.Tensor | None


class ViTacACT(nn.Module):
    """The ViTac-Tracing policy network; see the module docstring for the data flow."""

    def __init__(self, config: PolicyConfig):
        super().__init__()
        self.config = c = config
        d = c.d_model
        if c.use_vae:
            self.vae_cls = nn.Embedding(1, d)
            self.vae_state_proj = nn.Linear(c.state_dim, d)
            self.vae_action_proj = nn.Linear(c.action_dim, d)
            self.vae_encoder = TransformerEncoder(c.n_vae_encoder_layers, d, c.n_heads, c.dim_feedforward,
                                                  c.dropout, c.pre_norm)
            self.vae_latent_proj = nn.Linear(d, 2 * c.latent_dim)
            self.register_buffer("vae_pos", sinusoidal_1d(2 + c.chunk_size, d).unsqueeze(0), persistent=False)
        self.latent_proj = nn.Linear(c.latent_dim, d)
        self.state_proj = nn.Linear(c.state_dim, d)
        self.token_pos = nn.Embedding(2, d)  # learned positions of the [z, state] tokens
        self.backbones = nn.ModuleDict({cam: ResNet18(c.backbone_width, c.backbone_norm) for cam in c.cameras})
        self.feature_proj = nn.ModuleDict({cam: nn.Conv2d(8 * c.backbone_width, d, 1) for cam in c.cameras})
        self.modality = nn.ParameterDict({cam: nn.Parameter(torch.zeros(d)) for cam in c.cameras})
        for p in self.modality.values():
            nn.init.normal_(p, std=0.02)
        self.encoder = TransformerEncoder(c.n_encoder_layers, d, c.n_heads, c.dim_feedforward, c.dropout, c.pre_norm)
        self.decoder = TransformerDecoder(c.n_decoder_layers, d, c.n_heads, c.dim_feedforward, c.dropout, c.pre_norm)
        self.query_pos = nn.Embedding(c.chunk_size, d)
        self.action_head = nn.Linear(d, c.action_dim)
        self.completion_head = nn.Linear(d, 1) if c.use_completion_head else None

    # -- parameter groups ------------------------------------------------------------
    def backbone_parameters(self) -> list[nn.Parameter]:
        """Trainable parameters of the ResNet18 backbones (their own learning rate)."""
        return [p for p in self.backbones.parameters() if p.requires_grad]

    def head_parameters(self) -> list[nn.Parameter]:
        """Every other trainable parameter."""
        ids = {id(p) for p in self.backbones.parameters()}
        return [p for p in self.parameters() if p.requires_grad and id(p) not in ids]

    # -- inputs ----------------------------------------------------------------------
    def check_inputs(self, state: torch.Tensor, top: torch.Tensor, tactile: torch.Tensor,
                     actions: torch.Tensor | None = None) -> None:
        """Validate shapes against the config (kept out of ``forward`` so export sees no checks).

        Raises:
            InputError: a tensor of the wrong rank or size.
        """
        c = self.config
        if state.dim() != 2 or state.shape[1] != c.state_dim:
            raise InputError("state", f"(B, {c.state_dim})", describe_array(state))
        top_w = c.top_size[0] * (2 if c.top_start_frame else 1)  # the start frame beside the current one
        for name, img, (w, h), used in (("top", top, (top_w, c.top_size[1]), c.use_vision),
                                         ("tactile", tactile, c.tactile_size, c.use_tactile)):
            if used and (img.dim() != 4 or tuple(img.shape[1:]) != (3, h, w) or img.shape[0] != state.shape[0]):
                raise InputError(name, f"float (B={state.shape[0]}, 3, {h}, {w})", describe_array(img))
        if actions is not None and tuple(actions.shape[1:]) != (c.chunk_size, c.action_dim):
            raise InputError("actions", f"(B, {c.chunk_size}, {c.action_dim})", describe_array(actions))

    # -- forward ---------------------------------------------------------------------
    def encode_style(self, state: torch.Tensor, actions: torch.Tensor,
                     action_is_pad: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """CVAE encoder (eq. 3): ``(μ, log σ²)``, each ``(B, latent_dim)``."""
        b = state.shape[0]
        cls = self.vae_cls.weight.unsqueeze(0).expand(b, -1, -1)  # (B, 1, D)
        tokens = torch.cat([cls, self.vae_state_proj(state).unsqueeze(1), self.vae_action_proj(actions)], dim=1)
        keep = None
        if action_is_pad is not None:
            keep = torch.cat([torch.ones(b, 2, dtype=torch.bool, device=state.device), ~action_is_pad], dim=1)
        # only the CLS output is read: its last layer computes that row alone (exact, ~1/5 less work)
        out = self.vae_encoder(tokens, self.vae_pos.to(tokens.dtype), keep, n_out=1)[:, 0]  # (B, D)
        stats = self.vae_latent_proj(out)
        return stats[:, : self.config.latent_dim], stats[:, self.config.latent_dim:]

    def _camera_tokens(self, camera: str, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        feat = self.feature_proj[camera](self.backbones[camera](image))  # (B, D, h, w)
        b, d, h, w = feat.shape
        tokens = feat.flatten(2).transpose(1, 2)  # (B, h·w, D)
        pos = sinusoidal_2d(h, w, self.config.d_model, device=feat.device).to(tokens.dtype)
        pos = pos + self.modality[camera].to(tokens.dtype)
        return tokens, pos.unsqueeze(0)

    def forward(self, state: torch.Tensor, top: torch.Tensor, tactile: torch.Tensor,
                actions: torch.Tensor | None = None, action_is_pad: torch.Tensor | None = None):
        """Inference (no ``actions``): ``(actions_hat (B, k, A), completion_hat (B, k) | None)``.

        Training (``actions (B, k, A)`` normalised, ``action_is_pad (B, k)`` bool): a
        :class:`PolicyPrediction`. See the module docstring.
        """
        c = self.config
        b = state.shape[0]
        mu = log_sigma_x2 = None
        if actions is not None and c.use_vae:
            mu, log_sigma_x2 = self.encode_style(state, actions, action_is_pad)
            z = mu + torch.exp(0.5 * log_sigma_x2) * torch.randn_like(mu)  # reparameterisation
        else:
            z = torch.zeros(b, c.latent_dim, dtype=state.dtype, device=state.device)
        tokens = [torch.stack([self.latent_proj(z), self.state_proj(state)], dim=1)]  # (B, 2, D)
        pos = [self.token_pos.weight.unsqueeze(0)]
        images = {"top": top, "tactile": tactile}
        for camera in c.cameras:
            t, p = self._camera_tokens(camera, images[camera])
            tokens.append(t.to(tokens[0].dtype))
            pos.append(p.to(tokens[0].dtype))
        x = torch.cat(tokens, dim=1)  # (B, S, D)
        memory_pos = torch.cat([p.to(x.dtype) for p in pos], dim=1)  # (1, S, D)
        memory = self.encoder(x, memory_pos)
        query_pos = self.query_pos.weight.unsqueeze(0).to(memory.dtype)  # (1, k, D)
        queries = torch.zeros(b, c.chunk_size, c.d_model, dtype=memory.dtype, device=memory.device)
        h = self.decoder(queries, memory, memory_pos, query_pos)  # (B, k, D)
        actions_hat = self.action_head(h)
        completion_hat = None
        if self.completion_head is not None:
            completion_hat = torch.sigmoid(self.completion_head(h)).squeeze(-1)  # (B, k)
        if actions is None:
            return actions_hat, completion_hat
        return PolicyPrediction(actions_hat, completion_hat, mu, log_sigma_x2)
