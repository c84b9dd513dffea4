"""Policies ``observation -> input`` loaded as planners by name in the tests
(``user_policy:push_to_goal``, ``user_policy:RECORDER``)."""

import numpy as np


def push_to_goal(observation):
    """A PD law on the measured contact point (the belief view's first entries), towards the
    goal at the origin; no torque."""
    position, velocity = observation[0:2], observation[3:5]
    return np.clip(np.append(-3.0 * position - 1.0 * velocity, 0.0), -5.0, 5.0)


class Recorder:
    """Keeps every observation it is called with (cleared at each episode's reset) and acts
    as ``push_to_goal``."""

    def __init__(self):
        self.seen = []

    def reset(self):
        self.seen = []

    def __call__(self, observation):
        self.seen.append(observation.copy())
        return push_to_goal(observation)


RECORDER = Recorder()
