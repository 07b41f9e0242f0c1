"""The six terms of eq. progress_loss: L = l_r L_reg + l_b L_bin + l_rank L_rank + l_e L_endpoint
+ l_s L_success + l_m L_mono.

A training batch is G groups of S consecutive windows taken from one skill segment, so every tensor here is
shaped ``(G, S)`` (bins ``(G, S, n_bins)``); the temporal terms compare windows inside a group.
"""

from __future__ import annotations

from dataclasses import dataclass

from harnesswam._optional import require
from harnesswam.progress.model import ProgressOutput

torch = require("torch", "train")
F = torch.nn.functional


@dataclass(frozen=True)
class LossConfig:
    """Weights and shapes of the six loss terms."""

    w_reg: float = 1.0  # lambda_r: continuous progress regression
    w_bin: float = 0.3  # lambda_b: progress-interval classification
    w_rank: float = 0.5  # lambda_rank: pairwise temporal ranking
    w_endpoint: float = 0.5  # lambda_e: endpoint anchoring (segment start -> 0, successful end -> 1)
    w_success: float = 1.0  # lambda_s: completion prediction
    w_mono: float = 0.5  # lambda_m: local monotonicity
    huber_delta: float = 0.1  # regression is Huber with this transition point
    rank_margin: float = 0.5  # a pair whose labels differ by dy must be predicted at least rank_margin * dy apart
    rank_min_gap: float = 1e-3  # label gaps below this are ties and are not ranked
    mono_tolerance: float = 0.0  # a step-to-step drop smaller than this is not penalised
    completion_pos_weight: float = 4.0  # BCE weight of the (rare) completed windows


@dataclass(frozen=True)
class ProgressTargets:
    """Labels of a batch of G x S windows."""

    progress: torch.Tensor  # (G, S) float target progress in [0, 1]
    completion: torch.Tensor  # (G, S) float 1 where the skill has completed
    bins: torch.Tensor  # (G, S) long progress-interval index
    start: torch.Tensor  # (G, S) bool: window ends on the segment's first frame
    end: torch.Tensor  # (G, S) bool: window ends on the last frame of a successful segment
    ordered: torch.Tensor  # (G,) bool: the group comes from a successful segment (progress should rise)


def progress_to_bins(progress: torch.Tensor, n_bins: int) -> torch.Tensor:
    """Interval index of each progress value: floor(p * n_bins), with p = 1 in the last bin."""
    return (progress.clamp(0.0, 1.0) * n_bins).long().clamp_(max=n_bins - 1)


def regression_loss(pred: torch.Tensor, target: torch.Tensor, delta: float) -> torch.Tensor:
    """L_reg: Huber distance between predicted and target progress."""
    return F.huber_loss(pred, target, delta=delta) / delta  # /delta keeps the scale of L1 for large errors


def bin_loss(bin_logits: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
    """L_bin: cross-entropy of the progress-interval distribution against the target interval."""
    return F.cross_entropy(bin_logits.reshape(-1, bin_logits.shape[-1]), bins.reshape(-1))


def ranking_loss(
    pred: torch.Tensor, target: torch.Tensor, ordered: torch.Tensor, margin: float, min_gap: float
) -> torch.Tensor:
    """L_rank: for every pair i, j in an ordered group with y_j > y_i, hinge on margin * (y_j - y_i) - (p_j - p_i)."""
    dy = target[:, None, :] - target[:, :, None]  # [g, i, j] = y_j - y_i
    dp = pred[:, None, :] - pred[:, :, None]
    pairs = (dy > min_gap) & ordered[:, None, None]
    if not bool(pairs.any()):
        return pred.sum() * 0.0
    return F.relu(margin * dy - dp)[pairs].mean()


def endpoint_loss(pred: torch.Tensor, start: torch.Tensor, end: torch.Tensor) -> torch.Tensor:
    """L_endpoint: squared error pulling segment-start windows to 0 and successful-end windows to 1."""
    anchored = start | end
    if not bool(anchored.any()):
        return pred.sum() * 0.0
    anchor = end.float()  # 1 at successful ends, 0 at starts
    return ((pred - anchor) ** 2)[anchored].mean()


def success_loss(completion_logit: torch.Tensor, completion: torch.Tensor, pos_weight: float) -> torch.Tensor:
    """L_success: binary cross-entropy of the completion probability c_t."""
    weight = torch.tensor(pos_weight, dtype=completion_logit.dtype)
    return F.binary_cross_entropy_with_logits(completion_logit, completion, pos_weight=weight)


def monotonicity_loss(pred: torch.Tensor, ordered: torch.Tensor, tolerance: float) -> torch.Tensor:
    """L_mono: penalise any drop p_t - p_{t+1} beyond tolerance between consecutive windows of an ordered group."""
    if pred.shape[1] < 2 or not bool(ordered.any()):
        return pred.sum() * 0.0
    drops = F.relu(pred[:, :-1] - pred[:, 1:] - tolerance)
    return drops[ordered].mean()


def progress_loss(
    out: ProgressOutput, targets: ProgressTargets, config: LossConfig
) -> tuple[torch.Tensor, dict[str, float]]:
    """Weighted sum of the six terms, and each term's value for logging. ``out`` is flat (G * S)."""
    g, s = targets.progress.shape
    p = out.progress.reshape(g, s)
    terms = {
        "reg": regression_loss(p, targets.progress, config.huber_delta),
        "bin": bin_loss(out.bin_logits.reshape(g, s, -1), targets.bins),
        "rank": ranking_loss(p, targets.progress, targets.ordered, config.rank_margin, config.rank_min_gap),
        "endpoint": endpoint_loss(p, targets.start, targets.end),
        "success": success_loss(out.completion_logit.reshape(g, s), targets.completion, config.completion_pos_weight),
        "mono": monotonicity_loss(p, targets.ordered, config.mono_tolerance),
    }
    weights = {
        "reg": config.w_reg,
        "bin": config.w_bin,
        "rank": config.w_rank,
        "endpoint": config.w_endpoint,
        "success": config.w_success,
        "mono": config.w_mono,
    }
    total = sum(weights[k] * v for k, v in terms.items())
    return total, {k: float(v.detach()) for k, v in terms.items()}
