"""A run's outputs appear together or not at all: staged out of sight, published by
renames, and what a killed run left is removed by the next run."""

import json
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from dualctrl_sim.cli import main
from dualctrl_sim.outputs import RunOutputs


def _visible(folder):
    return sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))


def _hidden(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_a_run_killed_while_staging_leaves_nothing_and_the_next_run_clears_it(tmp_path):
    out, rrd = tmp_path / "run", tmp_path / "elsewhere" / "episode.rrd"
    rrd.parent.mkdir()
    script = textwrap.dedent(f"""
        import sys, time
        from pathlib import Path
        from dualctrl_sim.outputs import RunOutputs
        with RunOutputs(Path({str(out)!r}), [Path({str(rrd)!r})]) as outputs:
            outputs.staged(Path({str(rrd)!r})).write_text("recording")
            outputs.staged(Path({str(out)!r}) / "summary.json").write_text("{{}}")
            print("staged", flush=True)
            time.sleep(60)
    """)
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "staged"
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    assert _visible(tmp_path) == ["elsewhere"] and _visible(rrd.parent) == []
    assert len(_hidden(tmp_path)) == 1 and len(_hidden(rrd.parent)) == 1  # the dead run's
    with RunOutputs(out, [rrd]) as outputs:
        outputs.staged(rrd).write_text("new")
        outputs.staged(out / "summary.json").write_text("{}")
        outputs.publish()
    assert _hidden(tmp_path) == [] and _hidden(rrd.parent) == []
    assert rrd.read_text() == "new" and _visible(out) == ["summary.json"]


def test_an_interrupted_run_publishes_nothing_and_an_existing_folder_keeps_its_run(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text("old")
    (out / "arrays.npz").write_text("old")
    with pytest.raises(KeyboardInterrupt), RunOutputs(out, []) as outputs:
        outputs.staged(out / "arrays.npz").write_text("new")
        raise KeyboardInterrupt
    assert (out / "summary.json").read_text() == "old" and _hidden(tmp_path) == []
    with RunOutputs(out, []) as outputs:
        outputs.staged(out / "arrays.npz").write_text("new")
        outputs.staged(out / "summary.json").write_text("new")
        outputs.publish()
    assert [(out / n).read_text() for n in ("arrays.npz", "summary.json")] == ["new", "new"]


def test_a_run_writes_its_outputs_and_leaves_no_temporaries(tmp_path):
    out, rrd = tmp_path / "run", tmp_path / "rec" / "episode.rrd"
    assert main(["run", "--steps", "3", "--out", str(out), "--rrd", str(rrd), "--quiet"]) == 0
    assert _visible(out) == ["arrays.npz", "summary.json"] and rrd.is_file()
    assert _hidden(tmp_path) == [] and _hidden(rrd.parent) == [] and _hidden(out) == []
    assert json.loads((out / "summary.json").read_text())["steps"] == 3
    with np.load(out / "arrays.npz", allow_pickle=False) as arrays:  # columns named beside
        assert list(arrays["action_columns"]) == ["Fx", "Fy", "T"]
        assert list(arrays["observation_columns"])[:2] == ["cx", "cy"]
        for name in arrays.files:
            if name.endswith("_columns"):
                assert arrays[name.removesuffix("_columns")].shape[-1] == arrays[name].size


@pytest.mark.parametrize(
    ("planner", "fault"),
    [
        ("user_planner:FailsAtStepTwo", "failed at step 2: RuntimeError: the solver ran out"),
        ("user_planner:ReturnsNaN", "failed at step 0: returned an invalid input"),
        ("user_planner:ReturnsTwoInputs", "failed at step 0: returned an invalid input"),
    ],
)
def test_a_planner_that_fails_at_run_time_is_one_line_exit_1_and_nothing_written(
    tmp_path, capsys, planner, fault
):
    out = tmp_path / "run"
    assert main(["run", "--planner", planner, "--steps", "4", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"planner {planner!r} {fault}" in err, err
    assert not out.exists() and _hidden(tmp_path) == []
    with pytest.raises(Exception, match="failed at step"):  # --debug: the traceback
        main(["--debug", "run", "--planner", planner, "--steps", "4", "--out", str(out)])
