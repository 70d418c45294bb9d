"""The replay buffers over the transitions of `sepsis_rl.data.views`: prioritised, and uniform.

The prioritised one is a sum-tree (Schaul et al. 2016) held in numpy and vectorised over stacked
seeds and over the batch: sampling descends the tree one level at a time for all S x B draws at
once, so a batch costs ~log2(N) numpy calls, not B Python calls. Table 5 fixes alpha 0.6,
beta 0.9 (not annealed) and eps 0.01.
"""

from __future__ import annotations

import numpy as np


class PrioritisedReplay:
    """Proportional prioritised sampling over a fixed offline data set, one sum-tree per stacked seed.

    P(i) = p_i / sum_j p_j with p_i = (|delta_i| + eps)^alpha; importance weight
    w_i = (N P(i))^-beta / max_batch w. Every transition starts at priority 1 (the usual "max priority
    for unseen data"). Draws are stratified: the total mass is cut into B equal segments, one draw each.

    The S seeds' sum-trees are the subtrees of one binary tree in one flat array (node i the sum of
    nodes 2i and 2i + 1): seed s's root is node `first_root + s` and its leaves (priorities) are
    nodes `(first_root + s) * n_leaves` on, so all S x B draws descend together with plain node
    arithmetic (a few numpy calls per level).
    """

    def __init__(
        self,
        size: int,
        rngs: list[np.random.Generator],
        alpha: float = 0.6,
        beta: float = 0.9,
        eps: float = 0.01,
    ):
        self.size, self.rngs, self.alpha, self.beta, self.eps = size, rngs, alpha, beta, eps
        self.depth = max(1, int(np.ceil(np.log2(size))))  # levels from a seed's root to its leaves
        self.n_leaves = 1 << self.depth
        self.first_root = 1 << int(np.ceil(np.log2(len(rngs))))
        self.roots = self.first_root + np.arange(len(rngs))[:, None]  # [S, 1]
        self.first_leaves = self.roots * self.n_leaves  # [S, 1]
        priorities = np.zeros((len(rngs), self.n_leaves))
        priorities[:, :size] = 1.0
        self._build(priorities)

    def _build(self, priorities: np.ndarray) -> None:
        """The tree from its leaves [S, n_leaves]: the same numbers as the incrementally updated one."""
        self.tree = np.zeros(2 * self.first_root * self.n_leaves)
        self.children = self.tree.reshape(-1, 2)  # row i: nodes 2i and 2i + 1
        low, high = self.first_root * self.n_leaves, (self.first_root + len(self.rngs)) * self.n_leaves
        self.tree[low:high] = priorities.ravel()
        for _ in range(self.depth):
            low, high = low // 2, high // 2
            self.tree[low:high] = self.children[low:high, 0] + self.children[low:high, 1]

    def priorities(self) -> np.ndarray:
        """p_i of every leaf, [S, n_leaves] (zero past the data)."""
        low = self.first_root * self.n_leaves
        return self.tree[low : low + len(self.rngs) * self.n_leaves].reshape(len(self.rngs), self.n_leaves)

    def total(self) -> np.ndarray:
        """sum_j p_j per seed, [S, 1]."""
        return self.tree[self.roots]

    def probabilities(self) -> np.ndarray:
        """P(i) for every transition, [S, N]."""
        return self.priorities()[:, : self.size] / self.total()

    def index_of_mass(self, mass: np.ndarray) -> np.ndarray:
        """The transition whose cumulative-priority interval holds `mass` ([S, B] in [0, total))."""
        node = np.repeat(self.roots, mass.shape[1], axis=1)
        mass = mass.copy()
        for _ in range(self.depth):  # go right iff the mass is past the left subtree's sum
            node <<= 1
            left_sum = self.tree[node]
            go_right = mass >= left_sum
            np.subtract(mass, left_sum, out=mass, where=go_right)
            node += go_right
        # rounding in the subtractions can push a draw into the zero-priority padding past the data
        return np.minimum(node - self.first_leaves, self.size - 1)

    def sample(self, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
        """Indices [S, B] and importance weights [S, B] (float32)."""
        offsets = np.stack([rng.random(batch_size) for rng in self.rngs])
        indices = self.index_of_mass((np.arange(batch_size) + offsets) / batch_size * self.total())
        # (N P(i))^-beta / max_batch (N P(j))^-beta = (p_i / min_batch p_j)^-beta: N and the total cancel
        priority = self.tree[self.first_leaves + indices]
        return indices, ((priority / priority.min(axis=1, keepdims=True)) ** -self.beta).astype(np.float32)

    def update(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """p_i = (|delta_i| + eps)^alpha for the sampled transitions, then re-sum their ancestors."""
        node = self.first_leaves + indices
        self.tree[node] = (np.abs(td_errors) + self.eps) ** self.alpha
        for _ in range(self.depth):
            node >>= 1
            pair = self.children[node]
            self.tree[node] = pair[..., 0] + pair[..., 1]

    def state_dict(self) -> dict:
        return {
            "priorities": self.priorities().copy(),
            "rngs": [rng.bit_generator.state for rng in self.rngs],
        }

    def load_state_dict(self, state: dict) -> None:
        self._build(np.array(state["priorities"], dtype=np.float64))
        for rng, rng_state in zip(self.rngs, state["rngs"]):
            rng.bit_generator.state = rng_state


class UniformReplay:
    """Uniform draws with replacement from a fixed offline data set, B per stacked seed (DQN's,
    d3rlpy's): no priorities to keep and no importance weights."""

    def __init__(self, size: int, rngs: list[np.random.Generator]):
        self.size, self.rngs = size, rngs

    def sample(self, batch_size: int) -> np.ndarray:
        """Indices [S, B]."""
        return np.stack([rng.integers(0, self.size, batch_size) for rng in self.rngs])
