"""Discrete BCQ (Fujimoto et al. 2019): Q-learning whose actions are restricted to those the
physicians plausibly take. An imitation network G(a | s) is trained by cross-entropy beside the
Q-network; an action is allowed where G(a | s) / max_a' G(a' | s) >= threshold (tau = 0.3), both in
the target

    y = r + gamma (1 - done) Q_target(s', argmax_{a' allowed at s'} Q(s', a'))

and in the greedy policy. The loss adds CE(G(s), a) + 0.01 mean(logits^2) (the original's penalty).

The filter is d3qn's `support_threshold` (d3qn.py, support.py), which every Q-learner has on by
default at BCQ's 0.3. bcq is still its own learner, not an alias: it keeps the part of BCQ's recipe
that d3qn (Raghu et al. 2017) does not share, mini-batches drawn uniformly from the fixed data set
where d3qn draws them by TD-error priority. `priority_alpha = 0` gives every transition the same
priority: uniform draws, importance weights 1.
"""

from __future__ import annotations

import pydantic

from sepsis_rl.policy.d3qn import D3QN, D3QNConfig


class BCQConfig(D3QNConfig):
    priority_alpha: float = pydantic.Field(
        0.0, ge=0, description="prioritisation exponent alpha; 0 (BCQ's): uniform mini-batches"
    )


class BCQ(D3QN):
    algo = "bcq"
    config_class = BCQConfig
