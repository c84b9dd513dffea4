"""A sweep: the spec's episodes not yet in the store, run by an executor and stored one by
one as they finish, with a progress bar (episodes done, rate, ETA) on stderr."""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass, field

from tqdm import tqdm

from dualctrl_sim.experiments.executors import run_tasks
from dualctrl_sim.experiments.spec import EpisodeTask, SweepSpec
from dualctrl_sim.experiments.store import ResultsStore


@dataclass
class SweepOutcome:
    """What a sweep did: episodes in the spec, already stored before it, stored by it
    (unstable or runaway ones counted apart), and the tasks that failed with an error (not
    stored, so the next run retries them)."""

    total: int
    already: int
    stored: int = 0
    unstable: int = 0
    failures: list[str] = field(default_factory=list)


def run_sweep(
    spec: SweepSpec,
    store: ResultsStore,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    progress: bool = True,
    only: Callable[[EpisodeTask], bool] | None = None,
) -> SweepOutcome:
    """Run every episode of ``spec`` missing from ``store`` (of those ``only`` keeps, if
    given), storing each as it finishes."""
    store.register(spec)
    tasks = [t for t in spec.tasks() if only is None or only(t)]
    done = store.done(spec.spec_hash)
    # Trial by trial across the conditions, so that a sweep stopped early holds every
    # condition at nearly the same number of trials (the order changes no result).
    missing = sorted((t for t in tasks if t.key[1:] not in done), key=lambda t: t.trial)
    outcome = SweepOutcome(total=len(tasks), already=len(tasks) - len(missing))
    if not missing:
        return outcome
    if progress:
        print(
            f"{spec.name}: {len(missing)} episodes to run on {workers} worker(s)",
            file=sys.stderr,
            flush=True,
        )
    with tqdm(
        total=len(tasks),
        initial=outcome.already,
        unit="ep",
        desc=spec.name,
        disable=not progress,
        file=sys.stderr,
        mininterval=0.5 if sys.stderr.isatty() else 10.0,
        dynamic_ncols=True,
    ) as bar:
        results = run_tasks(missing, workers, backend, address, _heartbeat(bar))
        for result in results:
            if result.row is None:
                task = result.task
                outcome.failures.append(
                    f"{task.planner} / {task.condition} / trial {task.trial}: {result.error}"
                )
                bar.write(f"episode failed: {outcome.failures[-1]}", file=sys.stderr)
            else:
                outcome.stored += int(store.add_episode(result.row))
                outcome.unstable += int(result.row["status"] != "ok")
            bar.update()
    return outcome


def _heartbeat(bar: tqdm) -> Callable[[list[str]], None]:
    """What the executor calls at least every second: the workers' compile notices as lines
    above the bar, and the bar redrawn on a terminal, so that its clock never stops while
    the workers compile."""

    def beat(messages: list[str]) -> None:
        for message in messages:
            bar.write(message, file=sys.stderr)
        if sys.stderr.isatty():
            bar.refresh()

    return beat
