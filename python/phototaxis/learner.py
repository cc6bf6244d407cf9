"""Learners in Python: the base class a learner implements, and the paper's learner.

A learner answers each sensor sample with an action and learns from the outcome of its
previous action. Its whole state fits a `payloads.LearnerState`: that is what it hands
over to the next learner (Rust or Python) and takes over from the previous one.
"""

import numpy as np

from .payloads import LearnerState, SensorSample

ACTION_COUNT = 5
#: The answer to a sample that is not valid: the motors stop.
ACTION_STOP = 0xFFFF_FFFF
FORWARD = 1

FRAME_PLACED = 1 << 0
FRAME_IDLE = 1 << 1
SAMPLE_INVALID_ANY = (1 << 16) | (1 << 17) | (1 << 18)
SAMPLE_STALE = 1 << 19


def follows_action(sample):
    """True when the sample is the outcome of an executed action."""
    return sample.flags & (FRAME_PLACED | FRAME_IDLE) == 0


def is_valid(sample):
    """True when every channel passed validation and the frame was fresh."""
    return sample.flags & (SAMPLE_INVALID_ANY | SAMPLE_STALE) == 0


class Learner:
    """What a learner is. A learner of one's own implements `decide`, `update` and its
    weights (`weights` and `load_weights`); this class keeps the rules every learner of the
    set follows (`on_sample`) and its `state`, which is what it hands over.

    The state is a `LearnerState`: the 5 x 3 weights, the counters, the pending transition
    (the inputs and action of the last sample, learned from when the next sample shows what
    that action did), the last sample answered and the exploration seed. A learner whose
    model does not fit 15 weights can still run in the slot, but it hands over only that."""

    #: Samples of one run are numbered this far apart (runs in flight share a stream).
    frame_stride = 1

    def __init__(self, seed=1):
        self.seed_words = [seed & 0xFFFF_FFFF, (seed >> 32) & 0xFFFF_FFFF] + [0] * 6
        self.pending = None  # (inputs, action, seq)
        self.last_answer = None  # (seq, action)
        self.last_explored = False
        self.updates = self.decisions = self.explorations = 0
        self.run = 0

    def decide(self, inputs):
        """The action (0..4) for the learner inputs of a valid sample, and whether it
        explored."""
        raise NotImplementedError

    def update(self, inputs, action, target):
        """Learn that `action`, taken on `inputs`, led to the forward reading `target`;
        True when it learned (a transition it cannot learn from returns False)."""
        raise NotImplementedError

    def weights(self):
        """The 15 weights, action by action (5 rows of 3)."""
        raise NotImplementedError

    def load_weights(self, weights, seed_words):
        """Go on from these 15 weights, exploring from the generator these 8 words seed."""
        raise NotImplementedError

    def start_run(self, fresh):
        """A new run of the set begins: by default from `fresh`, the state the Rust learner
        starts that run from (its initial weights and seed, fresh counters)."""
        self.load_state(fresh)

    def on_sample(self, sample):
        """The action that answers `sample` (`ACTION_STOP` for an invalid one); `None` for a
        sample older than the last one answered. The last one again gets the same answer."""
        if self.last_answer is not None:
            seq, action = self.last_answer
            if sample.seq == seq:
                return action
            if sample.seq < seq:
                return None
        if self.pending is not None:
            inputs, action, seq = self.pending
            self.pending = None
            if (follows_action(sample) and is_valid(sample)
                    and seq + self.frame_stride == sample.seq):
                if self.update(inputs, action, sample.readings[FORWARD]):
                    self.updates += 1
        self.last_explored = False
        if not is_valid(sample):
            answer = ACTION_STOP
        else:
            inputs = [sample.inputs[0], sample.inputs[1], sample.inputs[2]]
            answer, self.last_explored = self.decide(inputs)
            self.decisions += 1
            self.explorations += int(self.last_explored)
            self.pending = (inputs, answer, sample.seq)
        self.last_answer = (sample.seq, answer)
        return answer

    def state(self):
        """Everything the learner is, as a `LearnerState` (generation and stamp are the
        set's)."""
        s = LearnerState()
        s.last_answered_seq = self.last_answer[0] if self.last_answer else 0
        s.updates, s.decisions, s.explorations = self.updates, self.decisions, self.explorations
        s.weights[:] = [float(w) for w in self.weights()]
        if self.pending is not None:
            inputs, action, _ = self.pending
            s.pending_inputs[:] = inputs
            s.pending_action = action
        else:
            s.pending_inputs[:] = [float("nan")] * 3
            s.pending_action = ACTION_STOP
        s.rng_seed[:] = self.seed_words
        s.run = self.run
        return s

    def load_state(self, state):
        """Go on from the state another learner (Rust or Python) handed over."""
        self.updates, self.decisions = state.updates, state.decisions
        self.explorations, self.run = state.explorations, state.run
        self.seed_words = list(state.rng_seed)
        self.load_weights(list(state.weights), self.seed_words)
        if state.pending_action != ACTION_STOP:
            self.pending = (list(state.pending_inputs), state.pending_action,
                            state.last_answered_seq)
        else:
            self.pending = None
        self.last_answer = (
            (state.last_answered_seq, state.pending_action) if state.decisions > 0 else None
        )


class PaperLearner(Learner):
    """The paper's learner: 5 actions x 3 inputs, no bias, NLMS towards the forward reading
    after the action, epsilon-greedy. With `epsilon` 0 it answers as the Rust learner does,
    step for step. Its exploration draws from numpy's generator, seeded from the state's
    seed words (not the Rust learner's ChaCha stream)."""

    def __init__(self, alpha=0.5, epsilon=0.2, seed=1, weights=None):
        super().__init__(seed)
        self.alpha = float(alpha)
        self.epsilon = float(epsilon)
        self.rng = np.random.default_rng(self.seed_words)
        self.w = (
            np.array(weights, dtype=np.float64).reshape(ACTION_COUNT, 3)
            if weights is not None
            else self.rng.random((ACTION_COUNT, 3))
        )

    def values(self, inputs):
        """Predicted forward reading after each action, summed in the Rust learner's order."""
        w = self.w
        return [w[a, 0] * inputs[0] + w[a, 1] * inputs[1] + w[a, 2] * inputs[2]
                for a in range(ACTION_COUNT)]

    def update(self, inputs, action, target):
        norm = inputs[0] * inputs[0] + inputs[1] * inputs[1] + inputs[2] * inputs[2]
        if not (norm > 0.0 and np.isfinite(norm) and np.isfinite(target)):
            return False
        w = self.w
        error = target - (w[action, 0] * inputs[0] + w[action, 1] * inputs[1]
                          + w[action, 2] * inputs[2])
        step = self.alpha / norm * error
        for i in range(3):
            w[action, i] += step * inputs[i]
        return True

    def decide(self, inputs):
        if self.rng.random() < self.epsilon:
            return int(self.rng.integers(ACTION_COUNT)), True
        values = self.values(inputs)
        best = max(values)
        ties = [a for a, v in enumerate(values) if v == best]
        pick = int(self.rng.integers(len(ties))) if len(ties) > 1 else 0
        return ties[pick], False

    def weights(self):
        return self.w.reshape(-1).tolist()

    def load_weights(self, weights, seed_words):
        self.w = np.array(weights, dtype=np.float64).reshape(ACTION_COUNT, 3)
        self.rng = np.random.default_rng(seed_words)


__all__ = ["Learner", "PaperLearner", "SensorSample", "LearnerState", "ACTION_STOP"]
