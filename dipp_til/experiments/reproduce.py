"""`python -m dipp_til.experiments reproduce --out runs/reproduce [--quick | --full]`: the paper's study on
synthetic data, with 95 % intervals and the claims called from them.

Stages (each skipped when its output exists, so a killed run resumes; cells are resumable one by one):
1. synthesise train + test scenarios and, with seed + 1, separate validation scenarios (synth_manifest.json
   keeps each scenario's latent ego profile); 2. process them into frames (train / test split by file;
   valid); 3. pretrain the small (or `--model_config default`) network one epoch at a time until the
   validation plan ADE has not improved for `patience` epochs, keeping the best epoch; 4. k-means users
   on the test split; 5. how well the users recover the latent profiles; 6. fine-tune and evaluate every
   cell of the table rows, the α and P ablations and the step curves (`runner`); 7. bootstrap intervals
   (`stats`), tables, step-curve figure, findings.md (`findings`), summary.json with stage / cell times.
"""

from __future__ import annotations

import csv
import json
import logging
import os
import resource
import threading
import time
from pathlib import Path

from dipp_til.config import FinetuneConfig, ModelConfig, TrainConfig
from dipp_til.data.dataset import list_frames
from dipp_til.evaluation.open_loop import OpenLoopConfig
from dipp_til.experiments.presets import Preset
from dipp_til.experiments.runner import ExperimentSettings

log = logging.getLogger(__name__)


def cpu_seconds() -> float:
    """CPU seconds of this process and its reaped children (worker pools; a pool's workers may be reaped,
    and so counted, during a later stage)."""
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + child.ru_utime + child.ru_stime


HEARTBEAT_S = 60.0  # how often a running stage writes the time it has taken so far


class Stages:
    """Timed stages, skipped when done; times (wall and CPU seconds, `cpu_seconds`) kept in `timings.json`.
    A stage run again after it finished (its output removed) adds to its times; `runs` counts them.
    A running stage writes its time so far under "unfinished" every `heartbeat_s` seconds and when it
    raises, so one that is stopped part way (killed, an error, the machine lost) leaves that time, up to its
    last heartbeat; the run that finishes it adds the unfinished time to its own and counts the invocations
    it took over in "interrupted". The CPU seconds of an unfinished part miss its worker processes that had
    not been reaped yet (a pool's workers are reaped when it closes)."""

    def __init__(self, out: Path, heartbeat_s: float = HEARTBEAT_S) -> None:
        self.path = out / "timings.json"
        self.times: dict = json.loads(self.path.read_text()) if self.path.is_file() else {}
        self.heartbeat_s = heartbeat_s
        self._lock = threading.Lock()

    def _write(self) -> None:
        with self._lock:  # the heartbeat thread and the stage's own end both write
            tmp = self.path.with_name(self.path.name + ".tmp")
            tmp.write_text(json.dumps(self.times, indent=2))
            os.replace(tmp, self.path)

    def run(self, name: str, done, fn, *args):
        if done():
            log.info("stage %s: done before (%s)", name, self.times.get(name, {}))
            return None
        log.info("stage %s …", name)
        t, c = time.perf_counter(), cpu_seconds()
        before = dict(self.times.get(name, {}))
        carried = before.pop("unfinished", {"wall": 0.0, "cpu": 0.0, "invocations": 0})

        def so_far() -> dict:
            return {
                "wall": round(carried["wall"] + time.perf_counter() - t, 1),
                "cpu": round(carried["cpu"] + cpu_seconds() - c, 1),
                "invocations": carried["invocations"] + 1,
            }

        def mark() -> None:
            self.times[name] = {**before, "unfinished": so_far()}
            self._write()

        stop = threading.Event()

        def beat() -> None:
            while not stop.wait(self.heartbeat_s):
                mark()

        heart = threading.Thread(target=beat, name=f"stage-{name}-heartbeat", daemon=True)
        heart.start()
        finished = False
        try:
            result = fn(*args)
            finished = True
        finally:
            stop.set()
            heart.join()
            if not finished:  # an error: leave the time so far for the run that finishes the stage
                mark()
        now = so_far()
        self.times[name] = {
            "wall": round(before.get("wall", 0.0) + now["wall"], 1),
            "cpu": round(before.get("cpu", 0.0) + now["cpu"], 1),
            "load_average": round(os.getloadavg()[0], 1),  # > cores: a shared machine (wall overstated)
            "runs": before.get("runs", 1 if "wall" in before else 0) + 1,
        }
        interrupted = before.get("interrupted", 0) + carried["invocations"]
        if interrupted:
            self.times[name]["interrupted"] = interrupted
        self._write()
        log.info("stage %s: %s", name, self.times[name])
        return result


def synthesise(p: Preset, out: Path, scenarios: int, seed: int) -> None:
    from dipp_til.data.synth.cli import write_dataset

    write_dataset(out, scenarios, seed, workers=p.workers, per_file=p.scenarios_per_file, progress=False)


def process(p: Preset, scen: Path, frames: Path, test_fraction: float) -> None:
    from dipp_til.data.process import main as process_main

    # no bar, as synthesise: the stage log lines report it
    argv = ["--load_path", str(scen), "--save_path", str(frames), "--workers", str(p.workers)]
    argv += ["--resume", "--no-progress"]
    if process_main(argv + ["--test_fraction", str(test_fraction)] * (test_fraction > 0)) != 0:
        raise RuntimeError(f"processing {scen} failed")
    (frames / "DONE").write_text("ok\n")


def check_sizes(p: Preset, frames: Path) -> dict:
    """Frame counts; stops the study when the test split is smaller than the preset requires."""
    sizes = {s: len(list_frames(frames / s)) for s in ("train", "test")}
    sizes["valid"] = len(list_frames(frames.parent / "frames_valid"))
    if sizes["test"] < p.min_test_frames:
        raise RuntimeError(f"test split has {sizes['test']} frames < {p.min_test_frames}: raise --scenarios")
    return sizes


def train_config(p: Preset, frames: Path, out: Path, epochs: int) -> TrainConfig:
    model = ModelConfig.small() if p.model_config == "small" else ModelConfig()
    return TrainConfig(
        name="pretrain",
        train_set=str(frames / "train"),
        valid_set=str(frames.parent / "frames_valid"),
        seed=p.seed,
        num_workers=0,
        pretrain_epochs=epochs,
        train_epochs=epochs,
        batch_size=p.pretrain_batch,
        learning_rate=p.pretrain_lr,
        log_dir=str(out),
        max_steps_per_epoch=p.steps_per_epoch,
        model=model,
    )


def _checkpoints(run_dir: Path) -> dict[int, Path]:
    """{epoch: checkpoint} of a pretraining run (names model_{epoch}_{valADE}.pth)."""
    return {int(c.stem.split("_")[1]): c for c in run_dir.glob("model_*.pth")}


def early_stop(history: list[dict], patience: int) -> tuple[int, bool]:
    """(best epoch by validation plan ADE, whether `patience` epochs have passed without improving it)."""
    if not history:
        return 0, False

    def score(r: dict) -> tuple[float, float]:  # a NaN validation ADE never counts as the best
        ade = r["val-planningADE"]
        return (ade if ade == ade else float("inf"), r["epoch"])

    best = min(history, key=score)
    return int(best["epoch"]), int(history[-1]["epoch"]) - int(best["epoch"]) >= patience


def pretrain_early_stopping(p: Preset, frames: Path, out: Path, progress: bool = True) -> Path:
    """Pretrain one epoch per call of `learning.pretrain` (resuming from the last epoch) until early
    stopping or `max_epochs`; returns the best epoch's checkpoint (also written to pretrain/BEST)."""
    from dipp_til.learning.pretrain import pretrain

    run_dir = out / "pretrain"
    history: list[dict] = []
    while True:
        ckpts = _checkpoints(run_dir)
        last = max(ckpts, default=0)
        if last:
            with (run_dir / "train_log.csv").open() as fh:
                history = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
            history = [r for r in history if r["epoch"] <= last]
        best, stop = early_stop(history, p.patience)
        if stop or last >= p.max_epochs:
            break
        t, c = time.perf_counter(), time.process_time()  # no worker processes here
        pretrain(train_config(p, frames, out, last + 1), resume=ckpts.get(last), progress=progress)
        _append_json(
            run_dir / "epoch_times.jsonl",
            {"epoch": last + 1, "wall": time.perf_counter() - t, "cpu": time.process_time() - c},
        )
    log.info("pretraining stopped after %d epochs; best epoch %d", last, best)
    (run_dir / "BEST").write_text(f"{ckpts[best]}\n")
    return ckpts[best]


def _append_json(path: Path, record: dict) -> None:
    with path.open("a") as fh:
        fh.write(json.dumps(record) + "\n")


def make_users(p: Preset, frames: Path, users: Path) -> None:
    from dipp_til.data.users import build_users

    summary = build_users(
        str(frames / "test"), str(users), p.dataset_size, p.num_users, p.frames_per_user, p.seed
    )
    small = {c: n for c, n in summary["class_counts"].items() if c != "stationary" and n < p.min_class_frames}
    if small:
        raise RuntimeError(
            f"k-means saw fewer than {p.min_class_frames} frames of {small}: raise --scenarios"
        )


def recovery(p: Preset, frames: Path, users: Path, scen: Path, out: Path) -> None:
    from dipp_til.experiments.recovery import recovery_markdown, user_recovery

    result = user_recovery(users, frames / "test", scen / "synth_manifest.json", p.num_users, seed=p.seed)
    (out / "user_recovery.json").write_text(json.dumps(result, indent=2))
    (out / "user_recovery.md").write_text(recovery_markdown(result))


def settings(p: Preset, out: Path, pretrained: Path, device: str, progress: bool) -> ExperimentSettings:
    frames = out / "frames"
    finetune = FinetuneConfig(
        pretrained=str(pretrained),
        train_set=str(frames / "train"),
        users=str(out / "users"),
        num_users=p.num_users,
        repeats=p.repeats,
        steps=p.steps,
        batch_size=p.batch_size,
        lr=p.lr,
        cf_lr=p.cf_lr,
        device=device,
        seed=p.seed,
    )
    evaluation = OpenLoopConfig(
        test_set=str(frames / "test"),
        max_frames=p.test_frames,
        batch_size=p.eval_batch_size,
        planner_iterations=p.planner_iterations,
        device=device,
    )
    return ExperimentSettings(
        finetune=finetune,
        evaluation=evaluation,
        out=str(out / "cells"),
        progress=progress,
        expert_cache=str(out / "cells" / "expert_classes.json"),
        jobs=p.jobs,
    )


def expert_cache(s: ExperimentSettings) -> None:
    from dipp_til.learning.finetune_data import expert_classes

    Path(s.out).mkdir(parents=True, exist_ok=True)
    expert_classes(s.finetune.train_set, cache_dir=s.out, progress=s.progress)


def run(p: Preset, out: Path, device: str = "cpu", progress: bool = True, bundle: Path | None = None) -> dict:
    """All stages; returns the summary written to `{out}/summary.json`. `bundle`: a `transfer` bundle
    whose pretrained network and finished cells this run takes instead of computing them."""
    from dipp_til.experiments import report, transfer

    out.mkdir(parents=True, exist_ok=True)
    (out / "preset.json").write_text(json.dumps(p.to_dict(), indent=2))
    scen, valid, frames, users = out / "scenarios", out / "scenarios_valid", out / "frames", out / "users"
    st = Stages(out)
    manifest = "synth_manifest.json"
    st.run("synthesise", (scen / manifest).is_file, synthesise, p, scen, p.scenarios, p.seed)
    st.run(
        "synthesise_valid", (valid / manifest).is_file, synthesise, p, valid, p.valid_scenarios, p.seed + 1
    )
    st.run("process", (frames / "DONE").is_file, process, p, scen, frames, p.test_fraction)
    st.run(
        "process_valid", (out / "frames_valid" / "DONE").is_file, process, p, valid, out / "frames_valid", 0
    )
    sizes = check_sizes(p, frames)
    best_file = out / "pretrain" / "BEST"
    if bundle is not None:
        transfer.import_pretrained(bundle, out)
    st.run("pretrain", best_file.is_file, pretrain_early_stopping, p, frames, out, progress)
    pretrained = Path(best_file.read_text().strip())
    st.run("users", (users / "user_expectations.json").is_file, make_users, p, frames, users)
    st.run("user_recovery", (out / "user_recovery.json").is_file, recovery, p, frames, users, scen, out)
    s = settings(p, out, pretrained, device, progress)
    st.run("expert_classes", Path(s.expert_cache).is_file, expert_cache, s)
    if bundle is not None:
        transfer.check_study(bundle, out)
        transfer.import_cells(bundle, Path(s.out))
    cells = report.study_cells(p)
    records = st.run("cells", lambda: False, report.run_study_cells, cells, s)
    summary = st.run("report", lambda: False, report.write_report, p, s, cells, records, out)
    summary = {**(summary or {}), "sizes": sizes, "stage_seconds": st.times, "pretrained": str(pretrained)}
    summary["total_wall_seconds"] = round(sum(t["wall"] for t in st.times.values()), 1)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary
