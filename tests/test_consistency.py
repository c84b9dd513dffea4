"""The consistency report: NEES and NIS of a case consistent by construction land in their
bands; `dualctrl estimators` filters the same recorded episodes with every estimator and
writes its report; bad specs and bad estimator settings are one line and exit code 2."""

import csv
import math

import numpy as np
import pytest
from scipy.stats import chi2

from dualctrl_sim.cli import main
from dualctrl_sim.experiments.consistency import (
    EstimatorEntry,
    FilterTrace,
    chi2_band,
    filter_episode,
    nees,
    record_episode,
    summarise,
)
from dualctrl_sim.scenario import Scenario
from dualctrl_sim.ukf import divergence_statistic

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
    for name in ("report.md", "consistency.csv", "consistency_over_time.csv", "anees.png",
                 "param_error.png"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    with (out / "consistency.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {(r["condition"], r["estimator"]) for r in rows} == {
        (c, e) for c in ("paper", "before") for e in ("ukf", "iukf", "ekf", "pf-small")
    }
    assert all(float(r["anees"]) > 0 for r in rows)
    text = (out / "report.md").read_text()
    assert "## paper" in text and "| pf-small |" in text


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
