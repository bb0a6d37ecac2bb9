"""Which cells share a fine-tuning run, and running the cells' jobs in one or several processes.

Training cells whose settings differ only in `steps` (same configuration, user, repeats, inputs, …) form
a group served by ONE fine-tuning run to the group's largest step count that also saves checkpoints at
the others' (`FinetuneConfig.snapshot_steps`; a snapshot after n steps is exactly the final checkpoint of
a run with steps n). Each cell is still evaluated and recorded under its own settings-hashed key. The run's
snapshot steps come from every member of the group, done or not, so a resumed study finds the same run
folder and reuses its checkpoints.

A job is one group's unfinished cells (the run's owner first) or one untrained cell. With `jobs` > 1 the
jobs go to that many spawned worker processes, one torch thread each (the longest jobs first); only the
parent writes `cells.jsonl`. Keys and records are those of a one-process run; the numbers agree with it to
float32 rounding (not bit for bit: ≈ 3e-7 relative on the test's cells).
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from dipp_til.evaluation.summary import json_safe
from dipp_til.experiments import runner
from dipp_til.experiments.grid import Cell
from dipp_til.experiments.runner import ExperimentSettings, Share, cell_settings

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Job:
    """cells: (key, cell) to run in order; share: the fine-tuning run they take their models from."""

    cells: tuple[tuple[str, Cell], ...]
    share: Share | None = None

    def cost(self) -> float:
        """Relative cost for ordering: model-steps of the run (NN&CF steps dearer), else one evaluation."""
        if self.share is None:
            return 0.0
        o = self.share.owner.options
        return float(o.get("steps", 0)) * (1.1 if o["structure"] == "nn_cf" else 1.0) + len(self.cells)


def share_key(cell: Cell, s: ExperimentSettings) -> str:
    """Hash of the cell's settings without the fine-tuning step count (equal within a shared run)."""
    st = cell_settings(cell, s)
    st["finetune"] = {k: v for k, v in st["finetune"].items() if k != "steps"}
    return hashlib.sha1(json.dumps(json_safe(st), sort_keys=True).encode()).hexdigest()


def plan_jobs(
    cells: Sequence[Cell], s: ExperimentSettings, keys: dict[str, str], done: dict[str, dict]
) -> list[Job]:
    """The jobs that run every unfinished cell once (grid order; each group at its first member)."""
    groups: dict[str, dict[str, Cell]] = {}  # share key (or cell key) → {cell key: first cell}
    for c in cells:
        groups.setdefault(share_key(c, s) if c.trains else keys[c.id], {}).setdefault(keys[c.id], c)
    jobs = []
    for members in groups.values():
        todo = [(k, c) for k, c in members.items() if k not in done]
        if not todo:
            continue
        first = next(iter(members.values()))
        if not first.trains:
            jobs.append(Job(tuple(todo)))
            continue
        owner_key, owner = max(members.items(), key=lambda kc: kc[1].options["steps"])
        snapshots = tuple(sorted(c.options["steps"] for k, c in members.items() if k != owner_key))
        todo.sort(key=lambda kc: kc[0] != owner_key)  # the owner trains; the others reuse its run
        jobs.append(Job(tuple(todo), Share(owner, owner_key, snapshots)))
    return jobs


def run_job(job: Job, s: ExperimentSettings) -> list[dict]:
    """Every cell of the job, in order (the fine-tuning run trains once, the others reuse it)."""
    return [runner.run_cell(cell, s, key, job.share) for key, cell in job.cells]


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


def _run_in_worker(job: Job, s: ExperimentSettings) -> list[dict]:
    return run_job(job, s)


def run_jobs(jobs: Sequence[Job], s: ExperimentSettings) -> Iterator[dict]:
    """Records as their cells finish: in this process (jobs = 1, grid order) or in `s.jobs` workers."""
    if s.jobs == 1 or len(jobs) <= 1:
        for job in jobs:
            for key, cell in job.cells:
                yield runner.run_cell(cell, s, key, job.share)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    quiet = s.replace(progress=False)  # no interleaved bars from the workers
    ordered = sorted(jobs, key=Job.cost, reverse=True)  # longest first: the workers end together
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(s.jobs, mp_context=ctx, initializer=_init_worker) as pool:
        futures = [pool.submit(_run_in_worker, j, quiet) for j in ordered]
        try:
            for future in as_completed(futures):
                yield from future.result()
        except BaseException:
            for f in futures:
                f.cancel()
            raise
