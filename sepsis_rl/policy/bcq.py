"""Discrete BCQ (Fujimoto et al. 2019): d3qn whose actions are restricted to those the physicians
plausibly take. An imitation network G(a | s) is trained by cross-entropy beside the Q-network;
an action is allowed where G(a | s) / max_a' G(a' | s) >= threshold (0.3), both in the target

    y = r + gamma (1 - done) Q_target(s', argmax_{a' allowed at s'} Q(s', a'))

and in the greedy policy. The loss adds CE(G(s), a) + 0.01 mean(logits^2) (the original's penalty).
The mechanism is d3qn's `support_threshold` (d3qn.py, support.py), which every Q-learner now has
on by default, so bcq trains exactly as d3qn's defaults do; the name stays for the literature and
for the runs and configs that use it.
"""

from __future__ import annotations

from sepsis_rl.policy.d3qn import D3QN, D3QNConfig


class BCQConfig(D3QNConfig):
    pass


class BCQ(D3QN):
    algo = "bcq"
    config_class = BCQConfig
