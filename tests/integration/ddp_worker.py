"""torchrun target of test_ddp: `train_pretrain.main(ARGS)`, each rank's trained weights saved to DUMP.

torchrun ... tests/integration/ddp_worker.py DUMP ARGS...   → DUMP/rank{r}.pt
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import torch

import train_pretrain
from dipp_til.learning import pretrain as pretrain_module


def main(argv: list[str]) -> int:
    dump, run = Path(argv[0]), pretrain_module.pretrain

    def pretrain_and_dump(config, resume=None):
        result = run(config, resume=resume)
        dump.mkdir(parents=True, exist_ok=True)
        torch.save(result["net"].state_dict(), dump / f"rank{os.environ.get('RANK', '0')}.pt")
        return result

    pretrain_module.pretrain = pretrain_and_dump  # train_pretrain.main imports it at call time
    return train_pretrain.main(argv[1:])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
