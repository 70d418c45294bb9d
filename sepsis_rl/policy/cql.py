"""Discrete CQL (Kumar et al. 2020; Kaushik et al. 2022 for sepsis): d3qn plus the conservative term

    loss = d3qn loss + alpha * mean_i [ logsumexp_a Q(s_i, a) - Q(s_i, a_i) ]     alpha = 0.003 (Table 5)

which pushes down Q on actions the physicians did not take and up on those they took, so the
greedy policy does not chase over-estimated, unseen actions.
"""

from __future__ import annotations

import pydantic
import torch

from sepsis_rl.policy.d3qn import D3QN, D3QNConfig


class CQLConfig(D3QNConfig):
    cql_alpha: float = pydantic.Field(0.003, ge=0, description="weight of the conservative term (Table 5)")


class CQL(D3QN):
    algo = "cql"
    config_class = CQLConfig

    def _extra_loss(self, q, q_taken, states, actions, index):
        return self.config.cql_alpha * (torch.logsumexp(q, dim=-1) - q_taken).mean(dim=1)
