"""A user-defined planner loaded by ``--planner user_planner:ConstantPush`` in the CLI tests."""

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
