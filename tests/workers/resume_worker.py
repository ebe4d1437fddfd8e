"""Subprocess for the crash test: trains one preference run with a log and checkpoints,
answering slowly so the parent can SIGKILL it mid-session."""
import sys

import torch

from hitl.log import ComparisonLog
from hitl.train import Algorithm2
from tests_support import InkRater, checkpointing_config, ink_run_specs  # tests/ is on PYTHONPATH (set by the test)


def main(log_path, out_dir, delay):
    torch.set_num_threads(1)
    rater = InkRater(delay=float(delay))
    log = ComparisonLog(log_path)
    algo = Algorithm2(ink_run_specs(), {rater.name: rater}, checkpointing_config(), log=log, out_dir=out_dir)
    print("ready", flush=True)
    algo.train()
    print("done", flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:])
