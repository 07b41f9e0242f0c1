"""F_phi: (p_t, c_t, pi_t^bin) = F(o_{t-L+1:t}, g_k) — per-view image features fused across the two views,
FiLM-conditioned on the prompt embedding, then a causal Transformer over the L timesteps."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from harnesswam._optional import require
from harnesswam.progress.encoders import EncoderConfig, build_image_encoder, to_tensor
from harnesswam.progress.text import MINILM_DIM, TextKind

torch = require("torch", "train")
nn = torch.nn


@dataclass(frozen=True)
class ProgressModelConfig:
    """Architecture of F_phi (stored in every checkpoint)."""

    encoder: EncoderConfig = field(default_factory=EncoderConfig)  # image encoder
    text: TextKind = TextKind.MINILM  # prompt embedding
    vocab: tuple[str, ...] = ()  # canonical prompts seen in training (rows of the learned embedding)
    window: int = 5  # L: timesteps per estimate
    n_views: int = 2  # camera views (agent, wrist)
    d_model: int = 128  # width of the fused per-timestep token
    n_layers: int = 4  # causal Transformer layers
    n_heads: int = 4  # attention heads
    ff_mult: int = 2  # feed-forward width = ff_mult * d_model
    dropout: float = 0.1  # dropout in the Transformer and on input features
    n_bins: int = 10  # progress intervals of pi^bin
    learned_text_dim: int = 64  # width of the learned prompt embedding

    def to_json(self) -> dict[str, Any]:
        return {
            "encoder": self.encoder.to_json(),
            "text": self.text.value,
            "vocab": list(self.vocab),
            "window": self.window,
            "n_views": self.n_views,
            "d_model": self.d_model,
            "n_layers": self.n_layers,
            "n_heads": self.n_heads,
            "ff_mult": self.ff_mult,
            "dropout": self.dropout,
            "n_bins": self.n_bins,
            "learned_text_dim": self.learned_text_dim,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ProgressModelConfig:
        ints = ("window", "n_views", "d_model", "n_layers", "n_heads", "ff_mult", "n_bins", "learned_text_dim")
        return cls(
            encoder=EncoderConfig.from_json(data["encoder"]),
            text=TextKind(data["text"]),
            vocab=tuple(data["vocab"]),
            dropout=float(data["dropout"]),
            **{k: int(data[k]) for k in ints},
        )


@dataclass(frozen=True)
class ProgressOutput:
    """Raw heads for a batch: progress in [0,1] (B,), completion logits (B,), bin logits (B, n_bins)."""

    progress: torch.Tensor
    completion_logit: torch.Tensor
    bin_logits: torch.Tensor

    @property
    def completion(self) -> torch.Tensor:
        return torch.sigmoid(self.completion_logit)

    @property
    def bins(self) -> torch.Tensor:
        return torch.softmax(self.bin_logits, dim=-1)


class ProgressNet(nn.Module):
    """The estimator network. ``encode_frames`` turns frames into per-view features; ``forward`` maps features of
    L timesteps plus a prompt to the heads of the last timestep."""

    def __init__(self, config: ProgressModelConfig) -> None:
        super().__init__()
        self.config = config
        d = config.d_model
        self.encoder = build_image_encoder(config.encoder)
        fdim = self.encoder.feature_dim
        # Standardisation of frozen features (set from training statistics; identity for the trainable CNN).
        self.register_buffer("feat_mean", torch.zeros(config.n_views, fdim))
        self.register_buffer("feat_std", torch.ones(config.n_views, fdim))
        self.in_drop = nn.Dropout(config.dropout)
        self.view_proj = nn.ModuleList(
            nn.Sequential(nn.Linear(fdim, d), nn.LayerNorm(d), nn.GELU()) for _ in range(config.n_views)
        )
        self.fuse = nn.Sequential(nn.Linear(config.n_views * d, d), nn.LayerNorm(d))
        match config.text:
            case TextKind.MINILM:
                self.text_embed = None
                text_dim = MINILM_DIM
            case TextKind.LEARNED:
                if not config.vocab:
                    raise ValueError("a learned text embedding needs a non-empty vocabulary")
                self.text_embed = nn.Embedding(len(config.vocab), config.learned_text_dim)
                text_dim = config.learned_text_dim
        self.film = nn.Linear(text_dim, 2 * d)
        nn.init.zeros_(self.film.weight)
        nn.init.zeros_(self.film.bias)
        self.text_token = nn.Linear(text_dim, d)
        self.pos = nn.Parameter(torch.zeros(config.window, d))
        nn.init.normal_(self.pos, std=0.02)
        layer = nn.TransformerEncoderLayer(
            d, config.n_heads, config.ff_mult * d, config.dropout, activation="gelu", batch_first=True, norm_first=True
        )
        self.temporal = nn.TransformerEncoder(layer, config.n_layers, enable_nested_tensor=False)
        self.out_norm = nn.LayerNorm(d)
        self.progress_head = nn.Linear(d, 1)
        self.completion_head = nn.Linear(d, 1)
        self.bin_head = nn.Linear(d, config.n_bins)
        self.register_buffer(
            "causal_mask", nn.Transformer.generate_square_subsequent_mask(config.window), persistent=False
        )

    @property
    def trainable_encoder(self) -> bool:
        return bool(self.encoder.trainable)

    def encode_frames(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 frames ``(N, V, H, W, 3)`` -> features ``(N, V, feature_dim)``."""
        n, v = frames.shape[:2]
        if v != self.config.n_views:
            raise ValueError(f"expected {self.config.n_views} views, got {v}")
        x = to_tensor(frames.reshape(n * v, *frames.shape[2:]), self.encoder.image_size)
        return self.encoder(x).reshape(n, v, -1)

    def text_vector(self, text: torch.Tensor) -> torch.Tensor:
        """Prompt input -> conditioning vector: MiniLM embeddings ``(B, 384)`` or vocabulary indices ``(B,)``."""
        if self.text_embed is None:
            return text.float()
        return self.text_embed(text.long())

    def forward(self, feats: torch.Tensor, text: torch.Tensor) -> ProgressOutput:
        """Features ``(B, L, V, D)`` and prompt input -> heads at the last of the L timesteps."""
        _, length, v, _ = feats.shape
        if length != self.config.window:
            raise ValueError(f"expected a window of {self.config.window} timesteps, got {length}")
        x = self.in_drop((feats - self.feat_mean) / self.feat_std)
        tokens = torch.cat([self.view_proj[i](x[:, :, i]) for i in range(v)], dim=-1)
        h = self.fuse(tokens)
        tv = self.text_vector(text)
        gamma, beta = self.film(tv).chunk(2, dim=-1)
        h = h * (1.0 + gamma[:, None]) + beta[:, None] + self.text_token(tv)[:, None] + self.pos[None]
        h = self.out_norm(self.temporal(h, mask=self.causal_mask, is_causal=True)[:, -1])
        return ProgressOutput(
            progress=torch.sigmoid(self.progress_head(h)[:, 0]),
            completion_logit=self.completion_head(h)[:, 0],
            bin_logits=self.bin_head(h),
        )

    def head_state_dict(self) -> dict[str, torch.Tensor]:
        """Parameters to store in a checkpoint: everything except a frozen pretrained encoder."""
        state = self.state_dict()
        if self.trainable_encoder:
            return state
        return {k: v for k, v in state.items() if not k.startswith("encoder.")}

    def load_head_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Inverse of ``head_state_dict`` (strict on every stored key)."""
        missing, unexpected = self.load_state_dict(state, strict=False)
        missing = [k for k in missing if self.trainable_encoder or not k.startswith("encoder.")]
        if missing or unexpected:
            raise ValueError(f"checkpoint does not match the model: missing {missing}, unexpected {unexpected}")
