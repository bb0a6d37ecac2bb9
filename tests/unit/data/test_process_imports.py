"""Frame processing runs without PyTorch: `python -m dipp_til.data process` (and `synth`) never import it.

torch costs ≈ 1.3 s of start-up and ≈ 200 MB of resident memory per process; a processing worker uses
numpy, scipy and protobuf only.
"""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]

CODE = """
import sys
import dipp_til.data.__main__, dipp_til.data.process, dipp_til.data.frames, dipp_til.data.synth
from dipp_til.config import DataConfig
from dipp_til.data.frames import scenario_frames
from tests.unit.data.frames.frame_scenes import grid_scenario
frames = [f for f in scenario_frames(grid_scenario(), DataConfig()) if f.arrays is not None]
assert frames, "the grid scenario gives frames"
print(sorted(m for m in sys.modules if m == "torch" or m.startswith("torch.")))
"""


def test_processing_imports_and_extraction_do_not_load_torch():
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]", out.stdout[-2000:]
