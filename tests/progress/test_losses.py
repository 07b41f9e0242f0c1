"""Each of the six progress-loss terms on hand-built tensors."""

import math

import pytest
import torch

from harnesswam.progress.losses import (
    LossConfig,
    ProgressTargets,
    bin_loss,
    endpoint_loss,
    monotonicity_loss,
    progress_loss,
    progress_to_bins,
    ranking_loss,
    regression_loss,
    success_loss,
)
from harnesswam.progress.model import ProgressOutput


def test_regression_zero_at_target_and_grows_with_error():
    y = torch.tensor([[0.0, 0.5, 1.0]])
    assert float(regression_loss(y.clone(), y, 0.1)) == 0.0
    small = float(regression_loss(y + 0.05, y, 0.1))
    large = float(regression_loss(y + 0.5, y, 0.1))
    assert 0.0 < small < large
    assert large == pytest.approx(0.5 - 0.05, rel=1e-5)  # L1 regime beyond delta (scaled by 1/delta)


def test_bins_cover_unit_interval():
    assert progress_to_bins(torch.tensor([0.0, 0.05, 0.1, 0.55, 0.999, 1.0]), 10).tolist() == [0, 0, 1, 5, 9, 9]


def test_bin_loss_low_for_right_bin_high_for_wrong():
    bins = torch.tensor([[2, 7]])
    right = torch.full((1, 2, 10), -10.0)
    right[0, 0, 2] = right[0, 1, 7] = 10.0
    wrong = torch.full((1, 2, 10), -10.0)
    wrong[0, 0, 5] = wrong[0, 1, 0] = 10.0
    assert float(bin_loss(right, bins)) < 1e-6
    assert float(bin_loss(wrong, bins)) > 10.0
    uniform = torch.zeros(1, 2, 10)
    assert float(bin_loss(uniform, bins)) == pytest.approx(math.log(10), rel=1e-5)


def test_ranking_zero_when_ordered_with_margin_positive_when_reversed():
    y = torch.tensor([[0.0, 0.2, 0.4, 0.6]])
    ordered = torch.tensor([True])
    assert float(ranking_loss(y.clone(), y, ordered, margin=0.5, min_gap=1e-3)) == 0.0
    assert float(ranking_loss(y.flip(-1), y, ordered, margin=0.5, min_gap=1e-3)) > 0.1
    flat = torch.full_like(y, 0.3)  # right order needs a gap of margin * dy
    assert float(ranking_loss(flat, y, ordered, margin=0.5, min_gap=1e-3)) > 0.0


def test_ranking_ignores_unordered_groups_and_ties():
    y = torch.tensor([[0.0, 0.5], [0.3, 0.3]])
    p = torch.tensor([[0.9, 0.1], [0.9, 0.1]])
    assert float(ranking_loss(p, y, torch.tensor([False, True]), 0.5, 1e-3)) == 0.0


def test_endpoint_pulls_start_to_zero_and_successful_end_to_one():
    start = torch.tensor([[True, False, False]])
    end = torch.tensor([[False, False, True]])
    good = torch.tensor([[0.0, 0.4, 1.0]])
    bad = torch.tensor([[0.5, 0.4, 0.5]])
    assert float(endpoint_loss(good, start, end)) == 0.0
    assert float(endpoint_loss(bad, start, end)) == pytest.approx(0.25)
    assert float(endpoint_loss(bad, torch.zeros_like(start), torch.zeros_like(end))) == 0.0


def test_success_loss_is_weighted_bce():
    labels = torch.tensor([[0.0, 1.0]])
    confident_right = torch.tensor([[-8.0, 8.0]])
    confident_wrong = torch.tensor([[8.0, -8.0]])
    assert float(success_loss(confident_right, labels, 1.0)) < 1e-3
    assert float(success_loss(confident_wrong, labels, 1.0)) > 7.0
    one_miss = torch.tensor([[-8.0, -8.0]])  # misses the positive only
    assert float(success_loss(one_miss, labels, 4.0)) == pytest.approx(
        4 * float(success_loss(one_miss, labels, 1.0)), rel=1e-3
    )


def test_monotonicity_penalises_drops_only():
    ordered = torch.tensor([True])
    assert float(monotonicity_loss(torch.tensor([[0.1, 0.2, 0.2, 0.5]]), ordered, 0.0)) == 0.0
    drop = float(monotonicity_loss(torch.tensor([[0.1, 0.4, 0.2, 0.5]]), ordered, 0.0))
    assert drop == pytest.approx(0.2 / 3)
    assert float(monotonicity_loss(torch.tensor([[0.1, 0.4, 0.2, 0.5]]), ordered, 0.25)) == 0.0
    assert float(monotonicity_loss(torch.tensor([[0.5, 0.1]]), torch.tensor([False]), 0.0)) == 0.0


def _targets(y, c, ordered):
    return ProgressTargets(
        progress=y,
        completion=c,
        bins=progress_to_bins(y, 10),
        start=torch.zeros_like(y).bool(),
        end=torch.zeros_like(y).bool(),
        ordered=ordered,
    )


def test_progress_loss_weights_each_term():
    y = torch.tensor([[0.1, 0.3, 0.6, 0.9]])
    targets = _targets(y, torch.tensor([[0.0, 0.0, 0.0, 1.0]]), torch.tensor([True]))
    pred = y.flip(-1).reshape(-1).clone().requires_grad_(True)
    out = ProgressOutput(progress=pred, completion_logit=torch.zeros(4), bin_logits=torch.zeros(4, 10))
    only = {
        k: LossConfig(**{f"w_{n}": float(n == k) for n in ("reg", "bin", "rank", "endpoint", "success", "mono")})
        for k in ("reg", "bin", "rank", "success", "mono")
    }
    for name, cfg in only.items():
        total, terms = progress_loss(out, targets, cfg)
        assert float(total.detach()) == pytest.approx(terms[name], rel=1e-5), name
        assert terms[name] > 0.0, name
    total, terms = progress_loss(out, targets, LossConfig())
    assert float(total.detach()) > terms["reg"]
    total.backward()
    assert pred.grad is not None and float(pred.grad.abs().sum()) > 0.0
