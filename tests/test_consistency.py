"""The consistency report: NEES and NIS of a case consistent by construction land in their
bands; `dualctrl estimators` filters the same recorded episodes with every estimator and
writes its report; bad specs and bad estimator settings are one line and exit code 2."""

import csv
import math

import numpy as np
import pytest
from scipy.stats import chi2

from dualctrl_sim.cli import main
from dualctrl_sim.estimators.base import divergence_statistic
from dualctrl_sim.experiments.consistency import (
    EstimatorEntry,
    FilterTrace,
    chi2_band,
    filter_episode,
    nees,
    nees_tail_threshold,
    record_episode,
    summarise,
    tails,
)
from dualctrl_sim.model import explosive
from dualctrl_sim.scenario import Scenario

ROOT = __import__("pathlib").Path(__file__).parents[1]


def test_chi2_band_is_the_chi_square_quantiles_of_the_pooled_average():
    for dof, samples in ((11, 1), (11, 40), (9, 2000)):
        low, high = chi2_band(dof, samples)
        total = dof * samples
        assert low == pytest.approx(chi2.ppf(0.025, total) / total, rel=1e-10)
        assert high == pytest.approx(chi2.ppf(0.975, total) / total, rel=1e-10)


def consistent_traces(rng, episodes=60, steps=30):
    """Traces of a filter that is consistent by construction: every error is drawn from
    its belief's covariance, every innovation from its own."""
    traces = []
    for _ in range(episodes):
        g = rng.normal(size=(11, 11))
        cov = g @ g.T / 11 + 1e-3 * np.eye(11)
        chol = np.linalg.cholesky(cov)
        errors = (chol @ rng.standard_normal((11, steps))).T
        trace = FilterTrace(
            nees=np.array([nees(e, cov) for e in errors]),
            nis=np.sum(rng.standard_normal((steps, 9)) ** 2, axis=1),
            divergence=np.array([divergence_statistic(e, cov) for e in errors]),
            param_error=errors[:, 6:],
            seconds=np.full(steps, 1e-5),
            repairs=np.zeros(steps),
            ess=np.full(steps, np.nan),
        )
        traces.append(trace)
    return traces


def test_a_consistent_filter_lands_in_its_bands_and_never_diverges():
    """Over 20 seeded repetitions a 95% band holds the consistent filter about 19 times."""
    summaries = [
        summarise("c", "e", consistent_traces(np.random.default_rng(seed), 20), 9, 0.25)
        for seed in range(20)
    ]
    for name in ("anees", "anis"):
        inside = [getattr(s, f"{name}_band")[0] <= getattr(s, name) <= getattr(s, f"{name}_band")[1]
                  for s in summaries]  # fmt: skip
        assert sum(inside) >= 16, (name, sum(inside))
    assert np.mean([s.anees_steps_in_band for s in summaries]) >= 0.9
    assert max(s.diverged_steps for s in summaries) < 0.01
    assert all(s.failed == 0 for s in summaries)


def test_an_overconfident_filter_falls_outside_its_band():
    traces = consistent_traces(np.random.default_rng(2))
    for trace in traces:
        trace.nees *= 4.0  # the covariance a quarter of the errors' spread
    summary = summarise("c", "e", traces, 9, 0.25)
    assert summary.anees > summary.anees_band[1]
    assert summary.anees_steps_in_band == 0.0


def test_a_consistent_filters_tails_are_the_chi_square_tails():
    traces = consistent_traces(np.random.default_rng(4), episodes=400, steps=50)  # 20,000 steps
    t = tails("all", traces)
    assert t.episodes == 400
    expected = chi2.ppf([0.5, 0.9, 0.99], 11) / 11
    np.testing.assert_allclose(t.quantiles, expected, rtol=0.05)
    assert t.beyond[0] < 0.006 and t.beyond[1] == 0.0  # 0.27% and 5.7e-7 expected
    assert nees_tail_threshold(3) == pytest.approx(chi2.isf(2.7e-3, 11), rel=1e-2)


def test_the_tails_count_a_blown_up_step_beyond_and_a_failed_one_nowhere():
    traces = consistent_traces(np.random.default_rng(5), episodes=2, steps=10)
    traces[0].nees[5:] = np.nan  # failed at step 5
    traces[1].nees[9] = np.inf  # blew up at the last step
    t = tails("all", traces)
    assert t.beyond[1] == pytest.approx(1 / 15)  # 15 steps counted, one beyond 5 sigma
    assert math.isfinite(t.anees)


def test_explosive_worlds_are_set_apart_in_the_tails():
    traces = consistent_traces(np.random.default_rng(6), episodes=4, steps=10)
    traces[3].nees *= 100.0  # the explosive world's filter runs away
    summary = summarise("c", "e", traces, 9, 0.25, explosive=[False, False, False, True])
    by = {t.worlds: t for t in summary.tails}
    assert [by[w].episodes for w in ("all", "stable", "explosive")] == [4, 3, 1]
    assert by["stable"].quantiles[2] < by["all"].quantiles[2] <= by["explosive"].quantiles[2]
    assert tails("explosive", []).episodes == 0


def test_a_world_is_explosive_where_its_explicit_step_is_unstable():
    stable = np.array([1.0, 1.0, 1.0, 0.5, 0.5])
    fast = np.array([0.0625, 3.0, 1.0, 0.5, 0.5])  # 1 - 0.1 * 3 / 0.0625 = -3.8
    assert not explosive(stable, 0.1, "euler") and explosive(fast, 0.1, "euler")
    assert explosive(np.stack([stable, fast]), 0.1, "authors")  # at any step
    assert not explosive(fast, 0.1, "zoh")  # e^(-dt mu_v / m) is always in (0, 1)


def test_nees_of_a_broken_belief_is_infinite_and_of_a_collapsed_one_huge():
    assert nees(np.array([np.nan, 0.0]), np.eye(2)) == math.inf
    assert nees(np.ones(2), np.zeros((2, 2))) > 1e11


def test_every_estimator_filters_the_same_recorded_episode():
    scenario = Scenario(steps=6, seed=9)
    episode = record_episode(scenario, "mpc-oracle")
    assert episode.inputs.shape == (6, 3) and episode.truth.shape == (7, 11)
    traces = {
        kind: filter_episode(
            episode, EstimatorEntry(kind, {"estimator": kind, "pf_particles": 200})
        )
        for kind in ("ukf", "iukf", "ekf", "pf")
    }
    for kind, trace in traces.items():
        assert not trace.failed and np.all(np.isfinite(trace.nees)), kind
    assert np.all(np.isfinite(traces["pf"].ess)) and np.all(traces["pf"].ess <= 200)
    assert np.all(np.isnan(traces["ukf"].ess))
    again = filter_episode(episode, EstimatorEntry("pf", {"estimator": "pf", "pf_particles": 200}))
    np.testing.assert_array_equal(again.nees, traces["pf"].nees)


def test_the_estimators_command_writes_its_report(tmp_path, capsys):
    out = tmp_path / "report"
    spec = ROOT / "configs" / "estimators_quick.toml"
    assert main(["estimators", str(spec), "--out", str(out), "--quiet"]) == 0
    for name in ("report.md", "consistency.csv", "consistency_tails.csv",
                 "consistency_over_time.csv", "anees.png", "param_error.png"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    with (out / "consistency.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {(r["condition"], r["estimator"]) for r in rows} == {
        (c, e) for c in ("paper", "before") for e in ("ukf", "iukf", "ekf", "pf-small")
    }
    assert all(float(r["anees"]) > 0 for r in rows)
    text = (out / "report.md").read_text()
    assert "## paper" in text and "| pf-small |" in text and "steps beyond 5 sigma" in text
    with (out / "consistency_tails.csv").open() as fh:
        tail_rows = list(csv.DictReader(fh))
    assert {r["worlds"] for r in tail_rows} == {"all", "stable", "explosive"}
    for r in tail_rows:  # the stable and the explosive worlds make up all of them
        if r["worlds"] == "all":
            parts = [q for q in tail_rows if (q["condition"], q["estimator"]) ==
                     (r["condition"], r["estimator"]) and q["worlds"] != "all"]  # fmt: skip
            assert sum(int(q["episodes"]) for q in parts) == int(r["episodes"])


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("estimators = ['kf']", "unknown estimator 'kf'"),
        ("estimators = ['v']\n[variants.v]\nestimator = 'pf'\nprocess_noise = 0.1",
         "'process_noise' is not an estimator's setting"),
        ("estimators = ['ukf']\nepisodes_typo = 3", "unknown key 'episodes_typo'"),
        ("estimators = ['v']\n[variants.v]\nestimator = 'pf'\npf_particles = 3",
         "pf_particles"),
    ],
)  # fmt: skip
def test_bad_consistency_specs_are_one_line_and_exit_2(tmp_path, capsys, body, message):
    head, _, rest = body.partition("\n")
    spec = tmp_path / "spec.toml"
    spec.write_text(f"[estimators]\nname = 'x'\nseed = 1\nepisodes = 3\n{head}\n{rest}\n")
    with pytest.raises(SystemExit) as exit_info:
        main(["estimators", str(spec), "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "pf_particles=5"], "pf_particles"),
        (["--set", "pf_shrinkage=nan"], "pf_shrinkage"),
        (["--set", "pf_proposal=optimal"], "pf_proposal"),
        (
            ["--set", "pf_proposal=unscented", "--measurement-timing", "before"],
            "pf_proposal 'unscented' measures after the step only",
        ),
        (["--set", "iukf_iterations=0"], "iukf_iterations"),
        (["--estimator", "ekf", "--discretisation", "zoh"], "Jacobians of the Euler step"),
        (["--ukf-backend", "filterpy", "--measurement-timing", "before"], "after the step only"),
        (["--ukf-backend", "filterpy", "--estimator", "pf"], "cannot run estimator 'pf'"),
    ],
)
def test_bad_estimator_settings_are_one_line_and_exit_2(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) as exit_info:
        main(["run", "--steps", "2", "--out", str(tmp_path / "run"), "--quiet", *args])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
