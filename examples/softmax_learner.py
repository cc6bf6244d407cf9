#!/usr/bin/env python3
"""A learner of one's own in the learner slot: the paper's linear model, trained by plain LMS
and choosing by softmax. `phototaxis swap-learner --robot R --exe examples/softmax_learner.py`"""
import numpy as np

from phototaxis.learner import Learner
from phototaxis.service import main


class SoftmaxLearner(Learner):
    def __init__(self, config):
        super().__init__()
        self.rate = 1e-5  # LMS step size, for readings of 0 to 100
        self.tau = config.get("learner", {}).get("tau", 1.0)  # temperature, reading units
        self.w = np.full((5, 3), 2 / 3)
        self.rng = np.random.default_rng(1)

    def decide(self, inputs):
        values = self.w @ np.asarray(inputs)
        p = np.exp((values - values.max()) / self.tau)
        action = int(self.rng.choice(5, p=p / p.sum()))
        return action, action != int(values.argmax())

    def update(self, inputs, action, target):
        x = np.asarray(inputs)
        if not (np.all(np.isfinite(x)) and np.isfinite(target)):
            return False
        self.w[action] += self.rate * (target - self.w[action] @ x) * x
        return True

    def weights(self):
        return self.w.reshape(-1).tolist()

    def load_weights(self, weights, seed_words):
        self.w = np.array(weights, dtype=np.float64).reshape(5, 3)
        self.rng = np.random.default_rng(seed_words)


if __name__ == "__main__":
    main(SoftmaxLearner)
