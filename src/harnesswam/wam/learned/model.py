"""The learned WAM's network, in the spirit of ACT sized for a 2-core CPU.

Each of the last L observations becomes one token: the agent and wrist views through their own small CNN (the
progress estimator's `SmallCNN`) and the normalised proprioception (q, u), fused by a linear map. A prompt token
(the MiniLM embedding of the skill prompt or the task instruction) and H learned query tokens join them; a
Transformer encoder mixes all L + 1 + H tokens and each query token is read out as one action of the chunk.

Joint targets are predicted relative to the current q (``q_target - q_t``, divided by a per-joint scale: the mean
absolute delta over the training data's chunks): a chunk then means "move this way from here", the same wherever
the arm is, and the values are small and well conditioned; absolute targets would make the network memorise arm
poses. The gripper command is predicted absolute (a target opening in [0, 1]).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from harnesswam._optional import require
from harnesswam.progress.encoders import EncoderConfig, SmallCNN, to_tensor
from harnesswam.progress.text import MINILM_DIM

torch = require("torch", "train")
nn = torch.nn

N_JOINTS = 7
STATE_DIM = N_JOINTS + 1  # q then u
ACTION_DIM = N_JOINTS + 1  # joint targets then gripper command


@dataclass(frozen=True)
class LearnedWAMConfig:
    """Architecture of the learned WAM (stored in every checkpoint)."""

    context: int = 4  # L: observations the policy sees (its memory; older ones are forgotten)
    horizon: int = 16  # H: actions per predicted chunk
    image_size: int = 64  # views are resized to image_size x image_size
    cnn_width: int = 16  # channels of the first CNN layer (doubles twice)
    image_dim: int = 128  # feature width of each view
    d_model: int = 128  # token width
    n_layers: int = 2  # Transformer encoder layers
    n_heads: int = 4  # attention heads
    ff_mult: int = 2  # feed-forward width = ff_mult * d_model
    dropout: float = 0.1  # dropout in the Transformer
    joint_limits: tuple[tuple[float, float], ...] = ()  # (low, high) per joint: chunks are clipped to them

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["joint_limits"] = [list(p) for p in self.joint_limits]
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> LearnedWAMConfig:
        known = {k: data[k] for k in cls.__dataclass_fields__ if k in data}
        unknown = sorted(set(data) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(f"unknown model_config keys {unknown}")
        known["joint_limits"] = tuple((float(lo), float(hi)) for lo, hi in known.get("joint_limits", ()))
        return cls(**known)

    def check(self) -> None:
        """Raise ValueError naming the first field that cannot build a model."""
        for name in ("context", "horizon", "image_size", "cnn_width", "image_dim", "d_model", "n_layers", "n_heads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model {self.d_model} is not a multiple of n_heads {self.n_heads}")
        if len(self.joint_limits) != N_JOINTS or any(lo >= hi for lo, hi in self.joint_limits):
            raise ValueError(f"joint_limits must be {N_JOINTS} (low, high) pairs with low < high")


class LearnedWAMNet(nn.Module):
    """(frames (B, L, 2, s, s, 3) uint8, state (B, L, 8), prompt (B, 384)) -> normalised chunk (B, H, 8)."""

    def __init__(self, config: LearnedWAMConfig) -> None:
        super().__init__()
        config.check()
        self.config = config
        enc = EncoderConfig(image_size=config.image_size, cnn_width=config.cnn_width)
        self.agent_encoder = SmallCNN(enc, out_dim=config.image_dim)
        self.wrist_encoder = SmallCNN(enc, out_dim=config.image_dim)
        d = config.d_model
        self.obs_proj = nn.Linear(2 * config.image_dim + STATE_DIM, d)
        self.prompt_proj = nn.Linear(MINILM_DIM, d)
        self.queries = nn.Parameter(torch.zeros(config.horizon, d))
        self.pos = nn.Parameter(torch.zeros(config.context + 1 + config.horizon, d))
        nn.init.normal_(self.queries, std=0.02)
        nn.init.normal_(self.pos, std=0.02)
        layer = nn.TransformerEncoderLayer(
            d, config.n_heads, config.ff_mult * d, config.dropout, activation="gelu", batch_first=True, norm_first=True
        )
        self.body = nn.TransformerEncoder(layer, config.n_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, ACTION_DIM)
        # normalisation measured on the training data (`set_normalisation`), saved with the weights
        self.register_buffer("state_mean", torch.zeros(STATE_DIM))
        self.register_buffer("state_std", torch.ones(STATE_DIM))
        self.register_buffer("delta_scale", torch.ones(N_JOINTS))

    def set_normalisation(self, states: torch.Tensor, deltas: torch.Tensor) -> None:
        """Proprioception mean/std from ``states`` (N, 8) and the per-joint scale of the chunk's joint deltas
        (their mean absolute value) from ``deltas`` (M, 7)."""
        self.state_mean.copy_(states.mean(0))
        self.state_std.copy_(states.std(0).clamp_min(1e-3))
        self.delta_scale.copy_(deltas.abs().mean(0).clamp_min(1e-3))

    def forward(self, frames: torch.Tensor, state: torch.Tensor, prompt: torch.Tensor) -> torch.Tensor:
        b, n = frames.shape[:2]
        s = self.config.image_size
        flat = frames.reshape(b * n, 2, *frames.shape[-3:])
        agent = self.agent_encoder(to_tensor(flat[:, 0], s))
        wrist = self.wrist_encoder(to_tensor(flat[:, 1], s))
        z = (state - self.state_mean) / self.state_std
        obs = self.obs_proj(torch.cat([agent.view(b, n, -1), wrist.view(b, n, -1), z], dim=-1))
        tokens = torch.cat([self.prompt_proj(prompt)[:, None], obs, self.queries.expand(b, -1, -1)], dim=1)
        out = self.norm(self.body(tokens + self.pos))
        return self.head(out[:, -self.config.horizon :])

    def to_actions(self, pred: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """Normalised chunk (B, H, 8) and current q (B, 7) -> absolute actions (joint targets, gripper)."""
        joints = q[:, None] + pred[..., :N_JOINTS] * self.delta_scale
        return torch.cat([joints, pred[..., N_JOINTS:]], dim=-1)

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
