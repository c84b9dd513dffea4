"""Algorithm 1 end to end on the linear truth with the MPC policies."""

import numpy as np

from dualctrl_sim.episode import STREAMS, episode_streams, run_episode
from dualctrl_sim.policies import PolicySetup, build_policy
from dualctrl_sim.scenario import Scenario

TIMING_KEYS = ("decision_time_ms_median", "decision_time_ms_max")


def untimed(summary):
    return {k: v for k, v in summary.items() if k not in TIMING_KEYS}


def test_oracle_without_noise_reaches_the_goal():
    s = Scenario(process_noise=0.0)
    result = run_episode(s, build_policy("mpc-oracle", s))
    summary = result.summary()
    assert summary["final_position_error"] < 0.1
    assert summary["final_speed"] < 0.1
    assert summary["planner_fallbacks"] == 0
    assert np.all(np.abs(result.action) <= s.u_max + 1e-12)


def test_same_seed_same_result_bit_for_bit():
    s = Scenario(seed=3, steps=20)
    a = run_episode(s, build_policy("mpc", s)).summary()
    b = run_episode(s, build_policy("mpc", s)).summary()
    assert untimed(a) == untimed(b)
    c = run_episode(s.replace(seed=4), build_policy("mpc", s)).summary()
    assert c["total_reward"] != a["total_reward"]


def test_the_planner_does_not_change_the_worlds_draws():
    s = Scenario(seed=5, steps=3)
    a = run_episode(s, build_policy("mpc", s))
    b = run_episode(s, build_policy("mpc-cautious", s))
    np.testing.assert_array_equal(a.true_hyperstate[0], b.true_hyperstate[0])
    np.testing.assert_array_equal(a.belief_mean[0], b.belief_mean[0])
    streams = episode_streams(5, 0)
    assert len({id(g) for g in streams.values()}) == len(STREAMS)


def test_mpc_is_on_average_no_better_than_the_oracle():
    totals = {"mpc": [], "mpc-oracle": []}
    for seed in range(20):
        s = Scenario(seed=seed, process_noise=0.01)
        for name in totals:
            totals[name].append(run_episode(s, build_policy(name, s)).summary()["total_reward"])
    assert np.mean(totals["mpc"]) <= np.mean(totals["mpc-oracle"])


def test_episode_arrays_are_consistent():
    s = Scenario(steps=10)
    r = run_episode(s, build_policy("mpc", s))
    assert r.true_hyperstate.shape == (11, 11) and r.action.shape == (10, 3)
    assert r.belief_cov.shape == (11, 11, 11)
    assert r.summary()["total_reward"] == float(r.reward.sum())
    assert np.all(r.true_hyperstate[:, 6:] >= s.param_lower_bound)


class RecordingPlanner:
    """Pushes nothing and remembers the beliefs it was shown."""

    def __init__(self):
        self.seen = []

    def act(self, belief, rng):
        self.seen.append(belief.mean.copy())
        return np.zeros(3), {}

    def reset(self):
        self.seen.clear()


def test_the_oracle_is_shown_the_true_hyperstate_and_others_the_belief():
    s = Scenario(steps=5)
    for knows, source in (("everything", "true_hyperstate"), ("nothing", "belief_mean")):
        planner = RecordingPlanner()
        result = run_episode(s, PolicySetup("rec", planner, knows=knows))
        np.testing.assert_array_equal(np.array(planner.seen), getattr(result, source)[:-1])


def test_cautious_filter_runs_with_inflated_process_noise():
    s = Scenario(steps=3, cautious_noise_factor=4.0)
    plain = run_episode(s, PolicySetup("a", RecordingPlanner()))
    cautious = run_episode(s, PolicySetup("b", RecordingPlanner(), filter_noise_factor=4.0))
    np.testing.assert_array_equal(plain.true_hyperstate, cautious.true_hyperstate)
    # Same inputs and observations; only the filter's process noise differs.
    for k in range(1, 4):
        assert np.trace(cautious.belief_cov[k][6:, 6:]) > np.trace(plain.belief_cov[k][6:, 6:])
    assert build_policy("mpc-cautious", s).filter_noise_factor == 4.0


def test_filterpy_backend_gives_the_same_episode():
    s = Scenario(steps=15, process_noise=0.001)
    fast = run_episode(s, build_policy("mpc-oracle", s))
    ref = run_episode(s.replace(ukf_backend="filterpy"), build_policy("mpc-oracle", s))
    np.testing.assert_array_equal(fast.action, ref.action)  # the oracle ignores the filter
    np.testing.assert_allclose(fast.belief_mean, ref.belief_mean, rtol=1e-6, atol=1e-6)
