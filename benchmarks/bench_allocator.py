"""glibc malloc settings (`dipp_til.allocator.keep_freed_memory`): fine-tuning step with and without.

One Algorithm-1 step as `bench_finetune` times it (NN and NN&CF structures, N = 64, the small network,
one torch thread) in fresh child processes: the baseline with glibc's defaults
(`DIPP_TIL_KEEP_FREED_MEMORY=0`, no MALLOC_* variables), the other with the settings applied before the
first tensor. Rounds alternate the two so that other load on the machine hits both alike. Reported per
set-up: median seconds per step, CPU user / system seconds and minor page faults per step (over the whole
child run: loading, the warm-up step and the timed steps, divided by the step count), peak resident
memory; and tuned / baseline ratios.
quick = N 16, one timed step.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from dipp_til.allocator import OPT_OUT, SETTINGS

CHILD = """
import json, resource, sys, time, logging
from pathlib import Path
tuned, structure, root = sys.argv[1] == "1", sys.argv[2], sys.argv[5]
batch, steps = int(sys.argv[3]), int(sys.argv[4])
if tuned:
    from dipp_til.allocator import keep_freed_memory
    assert keep_freed_memory()
import torch
torch.set_num_threads(1)
logging.disable(logging.INFO)
from benchmarks.bench_finetune import _time_structure
ws = {k: Path(root) / k for k in ("train", "users")}
ws["pre"] = Path(root) / "pre.pth"
r0 = resource.getrusage(resource.RUSAGE_SELF)
out = _time_structure(ws, structure, batch, steps, Path(root) / "run")
r1 = resource.getrusage(resource.RUSAGE_SELF)
n = steps + 1
print(json.dumps({
    "step_s": out["step_s_all"],
    "user_s_per_step": (r1.ru_utime - r0.ru_utime) / n,
    "sys_s_per_step": (r1.ru_stime - r0.ru_stime) / n,
    "minor_faults_per_step": (r1.ru_minflt - r0.ru_minflt) / n,
    "max_rss_mb": r1.ru_maxrss / 1024,
}))
"""


def _child(tuned: bool, structure: str, batch: int, steps: int, root: Path) -> dict[str, Any]:
    env = {k: v for k, v in os.environ.items() if k not in {name for _, _, name in SETTINGS}}
    env[OPT_OUT] = "1" if tuned else "0"
    env["OMP_NUM_THREADS"] = "1"
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1]), env.get("PYTHONPATH", "")])
    args = [sys.executable, "-c", CHILD, "1" if tuned else "0", structure, str(batch), str(steps), str(root)]
    done = subprocess.run(args, env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def run(quick: bool = False, rounds: int = 2) -> dict[str, Any]:
    from benchmarks.bench_finetune import _workspace

    batch, steps = (16, 1) if quick else (64, 2)
    result: dict[str, Any] = {"batch_size": batch, "steps_per_child": steps, "rounds": rounds, "threads": 1}
    with tempfile.TemporaryDirectory() as tmp:
        _workspace(Path(tmp))
        for structure in ("nn", "nn_cf"):
            runs: dict[str, list[dict]] = {"baseline": [], "keep_freed_memory": []}
            for _ in range(rounds):
                for name in runs:
                    runs[name].append(_child(name != "baseline", structure, batch, steps, Path(tmp)))
            summary = {}
            for name, rs in runs.items():
                summary[name] = {
                    "step_s_median": statistics.median(t for r in rs for t in r["step_s"]),
                    **{k: statistics.mean(r[k] for r in rs) for k in rs[0] if k != "step_s"},
                }
            base, tuned = summary["baseline"], summary["keep_freed_memory"]
            summary["ratio_step_s"] = tuned["step_s_median"] / base["step_s_median"]
            summary["ratio_minor_faults"] = tuned["minor_faults_per_step"] / base["minor_faults_per_step"]
            result[structure] = summary
    return result


if __name__ == "__main__":
    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
