"""PPO fine-tuning of a cloned policy: a value warm-up and a KL anchor to the clone.

A policy cloned from the planner (``python -m training.imitation clone``) starts PPO with a
good actor and an untrained critic. Its first advantages are noise, and plain PPO spends its
first updates unlearning the clone. Two remedies, both standard in BC-then-RL pipelines:

- **Value warm-up** (``value_warmup`` env-agent steps): until the run has taken that many steps,
  each update trains only the critic (its MLP and value head); the feature extractor and the
  actor are frozen, so the policy acts exactly as the clone while the critic learns its returns.
- **KL anchor** (``anchor_coef``): after each PPO update, one pass over the rollout's mini-batches
  minimizes ``anchor_coef x KL(anchor || policy)`` over the legal actions, the anchor being a
  frozen copy of the policy as the fine-tuning started. It is the behaviour-cloning term towards
  the clone (a cross-entropy against its action distribution), taken as a separate step after the
  PPO update, as the auxiliary phase of phasic policy gradient does, so that SB3's PPO loss stays
  untouched. ``train/anchor_kl`` in the logs is the mean KL before that step.

:func:`anchored` makes the subclass of PPO or MaskablePPO that does both.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from typing import Any

import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from torch import nn

#: The logit an illegal action gets (sb3-contrib's masked categorical uses the same): its
#: probability is 0 in float32 while every difference of log-probabilities stays finite.
MASKED_LOGIT = -1e8


def masked_kl(anchor_logits: torch.Tensor, logits: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """``KL(anchor || policy)`` per row over the legal actions, in nats.

    Args:
        anchor_logits: ``(batch, n_actions)`` unnormalized log-probabilities of the anchor.
        logits: ``(batch, n_actions)`` unnormalized log-probabilities of the policy.
        mask: ``(batch, n_actions)`` bool, True where legal (None: every action legal). Every row
            needs a legal action.

    Returns:
        ``(batch,)`` KL of the two softmaxes restricted to the legal actions (renormalized there).
    """
    if mask is not None:
        anchor_logits = anchor_logits.masked_fill(~mask, MASKED_LOGIT)
        logits = logits.masked_fill(~mask, MASKED_LOGIT)
    anchor_log_p = torch.log_softmax(anchor_logits, dim=-1)
    log_q = torch.log_softmax(logits, dim=-1)
    terms = anchor_log_p.exp() * (anchor_log_p - log_q)
    if mask is not None:
        terms = terms.masked_fill(~mask, 0.0)
    return terms.sum(dim=-1)


def critic_only_parameters(policy: nn.Module) -> set[int]:
    """The ids of the parameters the value warm-up trains: the critic's MLP and value head."""
    return {
        id(p) for module in (policy.mlp_extractor.value_net, policy.value_net) for p in module.parameters()
    }


class AnchorMixin:
    """PPO's ``train`` with a value warm-up before it and a KL step towards an anchor after it.

    Set up with :meth:`set_fine_tuning` after the starting weights are loaded.
    """

    value_warmup: int = 0
    anchor_coef: float = 0.0
    anchor: nn.Module | None = None

    def set_fine_tuning(self, value_warmup: int, anchor_coef: float) -> None:
        """Warm the critic up for ``value_warmup`` env-agent steps; anchor to the current policy
        with ``anchor_coef`` (0: no anchor).

        Raises:
            ValueError: a negative step count or coefficient.
        """
        if value_warmup < 0:
            raise ValueError(f"value_warmup={value_warmup!r} is out of range: allowed an integer >= 0")
        if not anchor_coef >= 0.0:
            raise ValueError(f"anchor_coef={anchor_coef!r} is out of range: allowed a finite number >= 0")
        self.value_warmup, self.anchor_coef = value_warmup, anchor_coef
        self.anchor = None
        if anchor_coef > 0.0:
            self.anchor = copy.deepcopy(self.policy)
            self.anchor.set_training_mode(False)
            self.anchor.requires_grad_(False)

    def warming_up(self) -> bool:
        """Whether the next update trains the critic only."""
        return self.num_timesteps <= self.value_warmup

    def train(self) -> None:
        warming = self.warming_up()
        critic = critic_only_parameters(self.policy)
        for parameter in self.policy.parameters():
            parameter.requires_grad_(not warming or id(parameter) in critic)
        try:
            super().train()
        finally:
            self.policy.requires_grad_(True)
        self.logger.record("train/value_warmup", float(warming))
        if self.anchor is not None and not warming:
            self._anchor_step()

    def _anchor_step(self) -> None:
        """One pass over the rollout's mini-batches minimizing ``anchor_coef x KL(anchor || policy)``."""
        self.policy.set_training_mode(True)
        kls = []
        for observations, masks in self._rollout_batches():
            with torch.no_grad():
                anchor_logits = self.anchor.get_distribution(observations).distribution.logits
            logits = self.policy.get_distribution(observations).distribution.logits
            kl = masked_kl(anchor_logits, logits, masks).mean()
            kls.append(kl.item())
            self.policy.optimizer.zero_grad()
            (self.anchor_coef * kl).backward()
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
        self.logger.record("train/anchor_kl", sum(kls) / len(kls))

    def _rollout_batches(self) -> Iterator[tuple[Any, torch.Tensor | None]]:
        """The rollout buffer's observations and action masks, in mini-batches of ``batch_size``."""
        for data in self.rollout_buffer.get(self.batch_size):
            masks = getattr(data, "action_masks", None)
            if masks is not None:
                masks = masks.reshape(len(data.actions), -1).bool()
            yield data.observations, masks


def anchored(algorithm: type[BaseAlgorithm]) -> type[BaseAlgorithm]:
    """The subclass of ``algorithm`` (SB3's PPO or sb3-contrib's MaskablePPO) with :class:`AnchorMixin`."""
    return type(f"Anchored{algorithm.__name__}", (AnchorMixin, algorithm), {})
