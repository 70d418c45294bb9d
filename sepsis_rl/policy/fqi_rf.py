"""Fitted Q iteration with a random forest (Ernst et al. 2005; Raghu et al. 2018 for sepsis).

    Q_0 = 0,   Q_k = forest fitted to  y = r + gamma (1 - done) max_a' Q_{k-1}(s', a')   on x = [s, onehot(a)]

80 trees (Table 5). Support (support.py): with `support_threshold` > 0 the states are clustered
(k-means, `n_clusters`) and both the max of the target and the greedy policy keep to the
actions with count(c, a) / max_a' count(c, a') >= threshold in the state's cluster: a forest
predicts some value for every (s, a), and the max over 25 actions picks the extrapolated ones.

The fitted forest is kept as plain node arrays (children, feature, threshold,
leaf value) and predicted by a vectorised walk, so a saved policy is tensors, never a pickle;
`tests/policy/test_fqi_rf.py` checks the walk against scikit-learn's own predict.

Resume: the forest of iteration k (from 0) is fitted with random_state = seed + k to the targets
the iterations before it computed, so a checkpoint holds only those targets and the curve:
resuming refits exactly the forests an uninterrupted run fits, and no forest is ever pickled.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import pydantic
import torch
from sklearn.ensemble import RandomForestRegressor

from sepsis_rl.config import Discount, StrictConfig
from sepsis_rl.data.views import Transitions
from sepsis_rl.policy.storage import LearnedPolicy
from sepsis_rl.policy.support import (
    Clustering,
    action_counts,
    allowed_from_counts,
    fit_clusters,
    nearest_centre,
    restrict,
)

TREE_ARRAYS = ("children_left", "children_right", "feature", "threshold", "value")


class FQIForestConfig(StrictConfig):
    n_trees: int = pydantic.Field(80, gt=0, description="trees of the forest (Table 5: 80)")
    iterations: int = pydantic.Field(10, gt=0, description="fitted-Q iterations (Bellman backups)")
    gamma: Discount = pydantic.Field(0.99, description="discount factor")
    min_samples_leaf: int = pydantic.Field(20, gt=0, description="smallest leaf of a tree")
    max_samples: float = pydantic.Field(0.5, gt=0, le=1, description="bootstrap fraction per tree")
    checkpoint_every: int = pydantic.Field(1, ge=0, description="iterations between checkpoints, 0 = none")
    support_threshold: float = pydantic.Field(
        0.3,
        ge=0,
        le=1,
        description="allowed if count(c, a) / max count(c, .) >= this in the state's cluster; 0: off",
    )
    n_clusters: int = pydantic.Field(750, gt=1, description="k-means clusters of the support counts")


def forest_arrays(forest: RandomForestRegressor) -> dict[str, torch.Tensor]:
    """All trees' nodes concatenated; children are global node indices, -1 at leaves."""
    parts: dict[str, list[np.ndarray]] = {name: [] for name in TREE_ARRAYS}
    roots, offset = [], 0
    for estimator in forest.estimators_:
        tree = estimator.tree_
        roots.append(offset)
        for name in ("children_left", "children_right"):
            children = getattr(tree, name).astype(np.int64)
            parts[name].append(np.where(children >= 0, children + offset, -1))
        parts["feature"].append(tree.feature.astype(np.int64))
        parts["threshold"].append(tree.threshold.astype(np.float64))
        parts["value"].append(tree.value[:, 0, 0].astype(np.float64))
        offset += tree.node_count
    arrays = {name: torch.from_numpy(np.concatenate(values)) for name, values in parts.items()}
    arrays["roots"] = torch.tensor(roots, dtype=torch.int64)
    return arrays


def predict_forest(arrays: dict[str, np.ndarray], inputs: np.ndarray) -> np.ndarray:
    """Mean over trees of each tree's leaf value; goes left where x <= threshold, as scikit-learn
    does (inputs cast to float32 first, compared in float64)."""
    inputs = np.asarray(inputs, dtype=np.float32).astype(np.float64)
    left, right = arrays["children_left"], arrays["children_right"]
    feature, threshold, rows = arrays["feature"], arrays["threshold"], np.arange(len(inputs))
    total = np.zeros(len(inputs))
    for root in arrays["roots"]:
        node = np.full(len(inputs), root, dtype=np.int64)
        active = left[node] >= 0
        while active.any():
            at = node[active]
            goes_left = inputs[rows[active], feature[at]] <= threshold[at]
            node[active] = np.where(goes_left, left[at], right[at])
            active = left[node] >= 0
        total += arrays["value"][node]
    return total / len(arrays["roots"])


class FittedQIterationForest(LearnedPolicy):
    algo = "fqi-rf"
    config_class = FQIForestConfig

    def __init__(
        self,
        config: FQIForestConfig | None = None,
        seeds: list[int] | tuple[int, ...] = (0,),
        device: str = "cpu",
        clustering: Clustering = fit_clusters,
    ):
        """`clustering`: the k-means of the support counts (support.py's Clustering)."""
        if len(seeds) != 1:
            raise ValueError("fqi-rf fits one seed at a time")
        self.config = config if config is not None else FQIForestConfig()
        self.seed = seeds[0]
        self.clustering = clustering
        self.curve_: list[dict[str, float]] = []

    def _inputs(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return np.concatenate([states, np.eye(self.n_actions, dtype=np.float32)[actions]], axis=1)

    def _q_all(self, predict, states: np.ndarray) -> np.ndarray:
        """[N, A] by predicting every (state, action) pair."""
        n = len(states)
        repeated = np.repeat(states, self.n_actions, axis=0)
        actions = np.tile(np.arange(self.n_actions), n)
        return predict(self._inputs(repeated, actions)).reshape(n, self.n_actions)

    def fit(
        self,
        transitions: Transitions,
        n_actions: int = 25,
        progress: Callable[..., None] | None = None,
        on_checkpoint: Callable[[dict[str, Any]], None] | None = None,
        resume_from: dict[str, Any] | None = None,
    ) -> "FittedQIterationForest":
        """config.iterations Bellman backups; `on_checkpoint(state)` every checkpoint_every; resume from a state."""
        config = self.config
        self.state_dim_, self.n_actions = transitions.state_dim, n_actions
        inputs = self._inputs(transitions.states, transitions.actions)
        self.support_ = {}
        if config.support_threshold > 0:
            centres, clusters = self.clustering(transitions.states, config.n_clusters, self.seed)
            self.support_ = {
                "centres": centres,
                "counts": action_counts(clusters, transitions.actions, len(centres), n_actions),
            }
        next_allowed = self.allowed_actions(transitions.next_states)
        first_iteration, targets, self.curve_ = 0, transitions.rewards.astype(np.float64), []
        if resume_from is not None:
            first_iteration, targets = self._load_training_state(resume_from, len(transitions))
        for iteration in range(first_iteration, config.iterations):
            forest = RandomForestRegressor(
                n_estimators=config.n_trees,
                min_samples_leaf=config.min_samples_leaf,
                max_samples=config.max_samples,
                random_state=self.seed + iteration,
                n_jobs=1,
            )
            forest.fit(inputs, targets)
            next_q = restrict(self._q_all(forest.predict, transitions.next_states), next_allowed).max(axis=1)
            new_targets = transitions.rewards + config.gamma * (1.0 - transitions.dones) * next_q
            change = float(np.abs(new_targets - targets).mean())
            targets = new_targets
            done = iteration + 1
            self.curve_.append(
                {
                    "step": done,
                    "seed": self.seed,
                    "mean_target_change": change,
                    "mean_q": float(forest.predict(inputs).mean()),
                }
            )
            if progress is not None:
                progress(done, config.iterations, change=change)
            if (
                on_checkpoint is not None
                and config.checkpoint_every
                and done % config.checkpoint_every == 0
                and done < config.iterations
            ):
                # targets is a new array each iteration, so the checkpoint shares nothing that changes
                on_checkpoint(
                    {
                        "step": done,
                        "seed": self.seed,
                        "targets": torch.from_numpy(targets),
                        "curve": list(self.curve_),
                    }
                )
        self.arrays_ = {name: tensor.numpy() for name, tensor in forest_arrays(forest).items()}
        return self

    def _load_training_state(self, state: dict[str, Any], n_transitions: int) -> tuple[int, np.ndarray]:
        """The iterations done and the targets of the next forest; the curve so far."""
        done, targets = int(state["step"]), state["targets"].numpy()
        if state["seed"] != self.seed:
            raise ValueError(f"checkpoint is for seed {state['seed']}, not {self.seed}")
        if len(targets) != n_transitions:
            raise ValueError(f"checkpoint has targets for {len(targets)} transitions, not {n_transitions}")
        if done >= self.config.iterations:  # the forest of its last iteration is not in it
            raise ValueError(
                f"checkpoint is after iteration {done}; ask for more than {self.config.iterations}"
            )
        self.curve_ = list(state["curve"])
        return done, targets

    def weights(self) -> dict[str, torch.Tensor]:
        return {
            **{name: torch.from_numpy(array) for name, array in self.arrays_.items()},
            **{f"support.{name}": torch.from_numpy(array) for name, array in self.support_.items()},
        }

    @classmethod
    def from_weights(cls, config, seed, state_dim, n_actions, weights, device="cpu"):
        policy = cls(config, seeds=[seed])
        policy.state_dim_, policy.n_actions = state_dim, n_actions
        policy.arrays_ = {
            name: tensor.numpy() for name, tensor in weights.items() if not name.startswith("support.")
        }
        policy.support_ = {
            name.removeprefix("support."): tensor.numpy()
            for name, tensor in weights.items()
            if name.startswith("support.")
        }
        return policy

    def allowed_actions(self, states: np.ndarray) -> np.ndarray | None:
        if not self.support_:
            return None
        allowed = allowed_from_counts(self.support_["counts"], self.config.support_threshold)
        return allowed[nearest_centre(states, self.support_["centres"])]

    def q_values(self, states: np.ndarray) -> np.ndarray:
        return self._q_all(
            lambda inputs: predict_forest(self.arrays_, inputs), np.asarray(states, np.float32)
        )
