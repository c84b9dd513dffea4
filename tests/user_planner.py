"""A user-defined planner loaded by ``--planner user_planner:ConstantPush`` in the CLI tests."""

import time

import numpy as np


class ConstantPush:
    """Pushes towards -x with a fixed force, whatever the belief."""

    def __init__(self, problem):
        self.u = np.array([-1.0, 0.0, 0.0])
        assert problem.scenario.u_max >= 1.0

    def act(self, belief, rng):
        return self.u, {}

    def reset(self):
        pass


class FailsAtStepTwo:
    """Raises at its third decision: a planner with a run-time fault."""

    def __init__(self, problem):
        self.calls = 0

    def act(self, belief, rng):
        self.calls += 1
        if self.calls == 3:
            raise RuntimeError("the solver ran out of patience")
        return np.zeros(3), {}

    def reset(self):
        self.calls = 0


class ReturnsNaN(ConstantPush):
    """Returns a NaN input."""

    def act(self, belief, rng):
        return np.array([np.nan, 0.0, 0.0]), {}


class ReturnsTwoInputs(ConstantPush):
    """Returns an input of the wrong shape."""

    def act(self, belief, rng):
        return np.zeros(2), {}


class OneMillisecond:
    """Decides in 1 ms (busy-waiting), pushing nowhere: the planner of the scorecard's
    timing in docs/scorecard.md."""

    def __init__(self, problem):
        pass

    def act(self, belief, rng):
        deadline = time.perf_counter() + 1e-3
        while time.perf_counter() < deadline:
            pass
        return np.zeros(3), {}

    def reset(self):
        pass
