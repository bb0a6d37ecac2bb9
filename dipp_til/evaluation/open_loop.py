"""Open-loop evaluation runner (README: open loop): in-domain on user frames, out-of-domain on the test split.

For each model (one checkpoint, or every user's checkpoint of a fine-tuning run):
1. in domain: each of its user's sets (all users' for a model without a user) → plan error @1s/@3s,
   style error against that user's class expectation;
2. out of domain: the test split → red light %, off route %, collision %, prediction ADE/FDE @5s and
   the style error against the user's (or every user's) class expectations;
3. write `frames.csv` (one row per frame), `summary.json`, `results.md` / `results.csv` (paper layout),
   `dipp_results.md` / `.csv` (DIPP's metrics and layout, test split) and, with `render > 0`, PNG
   scenes under `scenes/`. Plans with a non-finite value are counted (`nonfinite_plans`) and left
   out of every metric.
"""

from __future__ import annotations

import csv
import json
import logging
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Subset
from tqdm import tqdm

from dipp_til.choices import ClassifyBy, Structure, StructureLabel
from dipp_til.config import PlannerConfig
from dipp_til.data.dataset import FrameDataset, FrameLoader
from dipp_til.data.users import EXPECTATIONS_JSON, class_name, load_user_set
from dipp_til.evaluation import dipp_metrics, metrics, summary
from dipp_til.evaluation.inference import EvalModel, run_batch
from dipp_til.evaluation.models import load_eval_model
from dipp_til.evaluation.settings import OpenLoopConfig
from dipp_til.evaluation.tables import write_dipp_table, write_table
from dipp_til.style import FEATURE_NAMES, STYLE_CLASSES
from dipp_til.style.error import feature_distance
from dipp_til.types import ScenarioBatch

log = logging.getLogger(__name__)


def load_expectations(users_dir: str | Path) -> dict[tuple[int, str], list[float]]:
    """{(user, class name): 7-feature expectation} from `user_expectations.json` ({} without users)."""
    path = Path(users_dir) / EXPECTATIONS_JSON if users_dir else None
    if path is None or not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())["expectations"]
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: unreadable user expectations ({type(exc).__name__}: {exc})") from exc
    return {(int(u), cls): list(v) for cls, per in data.items() for u, v in per.items()}


def test_batches(cfg: OpenLoopConfig) -> Iterable[ScenarioBatch]:
    """Batches of the test split (first `max_frames` frames in file order when capped); a bad frame is
    skipped and named (`FrameLoader.skipped`)."""
    dataset = FrameDataset(cfg.test_set, skip_bad=True)
    if cfg.max_frames:
        dataset = Subset(dataset, range(min(cfg.max_frames, len(dataset))))
    return FrameLoader(dataset, batch_size=cfg.batch_size, shuffle=False, num_workers=cfg.num_workers)


def user_batches(users_dir: str, user: int, batch_size: int) -> Iterable[ScenarioBatch]:
    """Batches of a user's sets (straight then turn frames, missing sets skipped)."""
    sets = []
    for c in STYLE_CLASSES:
        try:
            arrays = load_user_set(users_dir, c, user)
        except FileNotFoundError:
            continue
        sets.append(ScenarioBatch.from_arrays(arrays, [str(i) for i in arrays["frame_ids"]]))
    if not sets:
        return
    frames = ScenarioBatch.concat(sets)
    for start in range(0, len(frames), batch_size):
        yield frames.index(list(range(start, min(start + batch_size, len(frames)))))


def batch_records(
    model: EvalModel,
    batch: ScenarioBatch,
    classify_by: str,
    domain: str,
    user: int,
    expectations: dict,
    offset: int = -1,
) -> tuple[list[dict], object]:
    """Per-frame records of one batch (stationary frames left out) and the raw BatchOutput.

    offset: the batch's first frame's position in the test split (-1 = not the test split); gives
    each record its PP-TIL test batch `test_batch` (position // summary.UPSTREAM_BATCH, -1 if none)."""
    res = run_batch(model, batch.to(_device(model)), classify_by)
    sub = batch.index(res.kept)
    values = metrics.open_loop_metrics(
        res.traj, res.predictions, sub.ref_line, sub.current_state, sub.ground_truth
    )
    gt = sub.ground_truth
    values.update(dipp_metrics.dipp_metrics(res.traj, res.predictions, sub.ref_line, sub.current_state, gt))
    finite = metrics.finite_plan(res.traj)
    rows = []
    for i in range(len(res.kept)):
        cls = class_name(int(res.classes[i]))
        feats = res.features[i].tolist()
        row = {
            "model": model.name,
            "domain": domain,
            "user": user,
            "class": cls,
            "frame_id": sub.frame_ids[i],
            "test_batch": (offset + int(res.kept[i])) // summary.UPSTREAM_BATCH if offset >= 0 else -1,
            "finite_plan": int(finite[i]),
        }
        row.update({k: float(v.value[i]) if bool(v.valid[i]) else math.nan for k, v in values.items()})
        row.update({f"f_{n}": f for n, f in zip(FEATURE_NAMES, feats)})
        target = expectations.get((user, cls))
        row["style_error_frame"] = (
            float(feature_distance(np.asarray(feats), np.asarray(target, dtype=np.float64)))
            if target is not None
            else math.nan
        )
        rows.append(row)
    return rows, res


def _device(model: EvalModel) -> torch.device:
    return next(model.predictor.parameters()).device


def evaluate_model(
    model: EvalModel,
    cfg: OpenLoopConfig,
    expectations: dict,
    render_dir: Path | None = None,
    skipped: dict[str, str] | None = None,
    progress: bool = True,
) -> tuple[list[dict], int]:
    """Records of one model over both domains, and the number of stationary frames left out.
    skipped: updated with the test frames skipped as bad ({path: reason}); progress: the test bar."""
    users = [model.user] if model.user is not None else sorted({u for u, _ in expectations})
    records, stationary = [], 0
    for u in users if cfg.users else []:
        for batch in user_batches(cfg.users, u, cfg.batch_size):
            rows, res = batch_records(model, batch, cfg.classify_by, "in", u, expectations)
            records += rows
            stationary += res.stationary
    drawn = position = 0
    loader = test_batches(cfg)
    for batch in tqdm(loader, desc=f"test {model.name}", leave=False, disable=not progress):
        rows, res = batch_records(
            model, batch, cfg.classify_by, "out", model.user or 0, expectations, position
        )
        position += len(batch)
        records += rows
        stationary += res.stationary
        if render_dir is not None and drawn < cfg.render:
            drawn += _render(render_dir, model, batch, res, cfg.render - drawn)
    if skipped is not None:
        skipped.update(loader.skipped)
    return records, stationary


def _render(out_dir: Path, model: EvalModel, batch: ScenarioBatch, res, limit: int) -> int:
    from dipp_til.viz import render_scene

    n = min(limit, len(res.kept))
    for i in range(n):
        j = int(res.kept[i])
        frame = {
            "ego": batch.ego[j],
            "neighbors": batch.neighbors[j],
            "map_lanes": batch.map_lanes[j],
            "map_crosswalks": batch.map_crosswalks[j],
            "ref_line": batch.ref_line[j],
            "gt_future_states": batch.ground_truth[j],
        }
        frame = {k: v.cpu().numpy() for k, v in frame.items()}
        render_scene(
            out_dir / f"{model.name}_{batch.frame_ids[j]}.png",
            frame,
            res.traj[i].numpy(),
            res.predictions[i].numpy(),
            title=f"{model.name} · {batch.frame_ids[j]}",
        )
    return n


DIPP_ONLY_KEYS = tuple(k for k in dipp_metrics.DIPP_METRIC_KEYS if k not in metrics.METRIC_KEYS)


def write_records(path: Path, records: Sequence[dict]) -> None:
    """Per-frame CSV (columns: identity, metric keys, features, frame style error)."""
    fields = [
        "model",
        "domain",
        "user",
        "class",
        "frame_id",
        "test_batch",
        *metrics.METRIC_KEYS,
        *summary.FEATURE_KEYS,
        "style_error_frame",
        *DIPP_ONLY_KEYS,
        "finite_plan",
    ]
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(records)


def planner_config(cfg: OpenLoopConfig) -> PlannerConfig:
    """Test-mode planner settings (`planner_iterations` Gauss-Newton iterations, `planner_compile`); the
    term list is each checkpoint's (`models.load_eval_model`). Also the closed-loop test's."""
    return PlannerConfig(
        cost_module=cfg.cost_module, test_iterations=cfg.planner_iterations, compile=cfg.planner_compile
    )


def missing_classes(records: Sequence[dict], out_domain: bool = True) -> list[str]:
    """Style classes (by ground truth) without an evaluated frame ("in/turn", ...) whose metrics would
    be silently absent: in the user sets always; in the test split only with `out_domain` (the whole
    split; a `max_frames` cap may leave a class out)."""
    missing = []
    for domain in sorted({str(r["domain"]) for r in records}):
        seen = {str(r["class"]) for r in records if r["domain"] == domain}
        gaps = [f"{domain}/{class_name(c)}" for c in STYLE_CLASSES if class_name(c) not in seen]
        if gaps and (domain == "in" or out_domain):
            missing += gaps
        elif gaps:
            log.warning("no evaluated frames of %s in this run", ", ".join(gaps))
    if missing:
        log.error("no evaluated frames of %s: those metrics are missing", ", ".join(missing))
    return missing


def check_cost_terms(cfg: OpenLoopConfig) -> None:
    """Fail early (ValueError / KeyError) where a checkpoint's term list disagrees with `cfg.cost_terms`,
    a term is not registered, or the `cost_weights` preset is missing for one of its terms."""
    from dipp_til.learning.checkpoint import load_checkpoint
    from dipp_til.learning.saved_terms import planner_config_for
    from dipp_til.planning.costs import make_terms, preset_weights
    from dipp_til.planning.costs.term_list import PRESETS

    for path in cfg.checkpoints:
        pcfg = planner_config_for(
            load_checkpoint(path), planner_config(cfg), cfg.cost_terms or None, cfg.cost_module, path
        )
        terms = make_terms(pcfg.cost_terms)
        if cfg.cost_weights in PRESETS:
            preset_weights(terms, cfg.cost_weights)


def run_open_loop(cfg: OpenLoopConfig, progress: bool = True) -> dict:
    """Evaluate every checkpoint of `cfg`; write the outputs; return the JSON summary (progress: the
    per-model test bars)."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    expectations = load_expectations(cfg.users)
    if cfg.eval_users:
        expectations = {k: v for k, v in expectations.items() if k[0] in cfg.eval_users}
    heads: dict = {}
    terms = cfg.cost_terms or None
    models = [
        load_eval_model(
            p, cfg.structure or None, cfg.cost_weights or None, planner_config(cfg), cfg.device, terms, heads
        )
        for p in cfg.checkpoints
    ]
    render_dir = out / "scenes" if cfg.render else None
    records, stationary, bad_frames = [], 0, {}
    for model in models:
        rows, skipped = evaluate_model(model, cfg, expectations, render_dir, bad_frames, progress)
        records += rows
        stationary += skipped
    write_records(out / "frames.csv", records)
    result = summary.summarise(records, expectations)
    nn_cf = models and models[0].structure == Structure.NN_CF
    structure = cfg.structure_label or (StructureLabel.NN_CF if nn_cf else StructureLabel.NN)
    row = summary.table_row(result, structure, cfg.label or "None")
    write_table([row], out / "results")
    test_records = [r for r in records if r["domain"] == "out"]
    dipp_row = summary.dipp_row(test_records, cfg.label or ", ".join(m.name for m in models))
    write_dipp_table([dipp_row], out / "dipp_results")
    nonfinite = sum(1 - r["finite_plan"] for r in records)
    if nonfinite:
        log.error("%d of %d plans are non-finite (NaN / inf), in no metric", nonfinite, len(records))
    report = {
        "config": cfg.to_dict(),
        "models": [m.name for m in models],
        "cost_terms": {m.name: list(m.term_names) for m in models},
        "stationary_frames": stationary,
        "nonfinite_plans": nonfinite,
        "frames_skipped": dict(sorted(bad_frames.items())),
        "missing_classes": missing_classes(records, not cfg.max_frames)
        if cfg.classify_by == ClassifyBy.GT
        else [],
        "summary": result,
        "row": row,
        "dipp_row": dipp_row,
    }
    (out / "summary.json").write_text(json.dumps(summary.json_safe(report), indent=2, default=str))
    log.info(
        "open-loop results in %s: %s", out, {k: round(v, 4) for k, v in row.items() if isinstance(v, float)}
    )
    return report
