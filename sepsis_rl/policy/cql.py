"""Discrete CQL (Kumar et al. 2020; Kaushik et al. 2022 for sepsis): d3qn plus the conservative term

    loss = d3qn loss + alpha * mean_i [ logsumexp_a Q(s_i, a) - Q(s_i, a_i) ]

which pushes down Q on actions the physicians did not take and up on those they took, so the
greedy policy does not chase over-estimated, unseen actions. The mechanism is d3qn's `cql_alpha`
(d3qn.py); cql is d3qn with it on by default, at Table 5's alpha = 0.003, tiny next to TD errors on
rewards of +-15. reports/policy_quality.md (the alpha rows) measures larger alphas beside it.
"""

from __future__ import annotations

import pydantic

from sepsis_rl.policy.d3qn import D3QN, D3QNConfig


class CQLConfig(D3QNConfig):
    cql_alpha: float = pydantic.Field(0.003, ge=0, description="weight of the conservative term (Table 5)")


class CQL(D3QN):
    algo = "cql"
    config_class = CQLConfig
