"""The detection loss of paper eq. 3.

    L = alpha / N_neg * sum BCE(p_neg, 0) + beta / N_pos * sum BCE(p_pos, 1)
        + 1 / N_pos * sum SmoothL1(P, G)

BCE is computed from logits (numerically stable); SmoothL1 runs over the 7 residuals of the
positive anchors and is summed over them, as in VoxelNet, each residual weighted by the
preset's ``box_weights`` (all 1 in eq. 3) with the knee at ``smooth_l1_beta``.

Eq. 3 averages the negatives' BCE over every negative anchor (8192 per sample in ``lite``, 70400
in ``paper``), nearly all on empty road, so the few dozen on clutter a car could be mistaken for
(walls, hedges, poles) weigh almost nothing. ``hard_negatives = k > 0`` (a training option, off
in eq. 3) adds online hard-negative mining: the mean BCE of each sample's k highest-loss *clear*
negatives (anchors overlapping no box: a car's own margin is NMS's business, not clutter),
weighted by alpha like the negatives' term.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch.nn import functional

from fcooper.model.anchors import AnchorTargets
from fcooper.model.config import DetectorConfig

__all__ = ["LossParts", "detection_loss"]


@dataclass(frozen=True)
class LossParts:
    """The scalar loss and its terms (for logging; ``hard`` is 0 without hard negatives)."""

    total: torch.Tensor
    negatives: torch.Tensor
    positives: torch.Tensor
    regression: torch.Tensor
    hard: torch.Tensor


def detection_loss(
    scores: torch.Tensor,
    deltas: torch.Tensor,
    targets: Sequence[AnchorTargets],
    config: DetectorConfig,
    hard_negatives: int = 0,
) -> LossParts:
    """scores: (B, K) logits, deltas: (B, K, 7), one :class:`AnchorTargets` per sample; the
    weights (alpha, beta, box_weights, smooth_l1_beta) are the preset's; ``hard_negatives``:
    per sample, how many of its highest-loss negatives are mined (0 = eq. 3 alone)."""
    labels = torch.stack([t.labels for t in targets]).to(scores.device)  # (B, K)
    goal = torch.stack([t.deltas for t in targets]).to(scores.device)  # (B, K, 7)
    pos, neg = labels == 1, labels == 0
    n_pos = pos.sum().clamp(min=1).float()
    n_neg = neg.sum().clamp(min=1).float()
    bce = functional.binary_cross_entropy_with_logits(scores, pos.float(), reduction="none")
    negatives = (bce * neg).sum() / n_neg
    positives = (bce * pos).sum() / n_pos
    weights = torch.tensor(config.box_weights, dtype=deltas.dtype, device=deltas.device)
    per_residual = functional.smooth_l1_loss(
        deltas[pos], goal[pos], reduction="none", beta=config.smooth_l1_beta
    )
    regression = (per_residual * weights).sum() / n_pos
    hard = scores.new_zeros(())
    if hard_negatives > 0:
        clear = neg & torch.stack([t.clear for t in targets]).to(scores.device)
        k = min(hard_negatives, scores.shape[1])
        hard = torch.where(clear, bce, torch.zeros_like(bce)).topk(k, dim=1).values.mean()
    total = config.alpha * (negatives + hard) + config.beta * positives + regression
    return LossParts(
        total, negatives.detach(), positives.detach(), regression.detach(), hard.detach()
    )
