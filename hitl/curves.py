"""Training curves to watch while Algorithm 2 trains, written through TorchRL's own loggers
(``torchrl.record.loggers.get_logger``):

- ``"csv"`` (default): ``CSVLogger``, one file per scalar under ``DIR/training/scalars/``, a
  ``step,value`` line per entry, flushed as written (``tail -f`` or any spreadsheet reads it live);
- ``"tensorboard"``: ``TensorboardLogger``, event files under ``DIR/training/`` for
  ``tensorboard --logdir DIR`` (needs the optional extra: ``pip install -e '.[tensorboard]'``);
- ``"none"``: nothing.

Scalars, named ``RUN/NAME`` per run (e.g. ``Ada/3/0/loss_D``, a folder per run in CSV, a section
per user in TensorBoard): ``loss_D`` (eq. 7) and ``loss_G`` (eq. 11) every ``every`` iterations,
``loss_H`` (eq. 2, mean over the ensemble, last minibatch) at every preference round; per
group, ``group/d_real``, ``group/d_fake``, ``group/alpha`` (eq. 13) and, at the rounds,
``group/h_accuracy``.  The step is the iteration i.  The curves only read what training
computed: they change no number.  A resumed run logs again from its checkpoint's iteration, so
a CSV file may hold a step twice (the later line is the resumed run's, with the same value).
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

from sim.config import ConfigError

LOGGERS = ("csv", "tensorboard", "none")
EXPERIMENT = "training"  # the logger's experiment name: the folder under the log directory


def check_logger(kind: str) -> None:
    """Refuse an unknown logger, or TensorBoard without its package, before any work."""
    if kind not in LOGGERS:
        raise ConfigError(f"logger must be one of {', '.join(LOGGERS)}; got {kind!r}")
    if kind == "tensorboard" and importlib.util.find_spec("tensorboard") is None:
        raise ConfigError("logger 'tensorboard' needs the tensorboard package: pip install -e '.[tensorboard]' "
                          "(or use --logger csv)")


class TrainingCurves:
    """``algo.train(on_iteration=curves)`` logs the curves of ``algo``'s runs (module doc)."""

    def __init__(self, kind: str, log_dir: str | Path, every: int = 10):
        check_logger(kind)
        if every < 1:
            raise ConfigError(f"the curves' interval must be >= 1 iteration; got {every}")
        self.kind, self.every, self.log_dir = kind, int(every), Path(log_dir)
        self.logger = None
        if kind != "none":
            from torchrl.record.loggers import get_logger

            self.logger = get_logger(kind, logger_name=str(self.log_dir), experiment_name=EXPERIMENT)

    def __call__(self, algo, i: int) -> None:
        if self.logger is None:
            return
        log = self.logger.log_scalar
        losses, metrics = algo.last_losses, algo.history[-1]
        runs = [s.run for s in algo.specs]
        if "H" in losses and "h_accuracy" in metrics:  # a preference round (Algorithm 2, lines 6-9)
            for p, r in enumerate(algo.pref_idx):
                value = float(losses["H"][p])
                if value == value:  # NaN: no answer for this run yet
                    log(f"{runs[r]}/loss_H", value, step=i)
            log("group/h_accuracy", float(metrics["h_accuracy"]), step=i)
        if (i + 1) % self.every and i + 1 != algo.cfg.T:
            return
        for name in ("D", "G"):
            for r, value in enumerate(losses[name].tolist()):
                log(f"{runs[r]}/loss_{name}", value, step=i)
        for key in ("d_real", "d_fake", "alpha"):
            log(f"group/{key}", float(metrics[key]), step=i)

    def close(self) -> None:
        """Close the logger's files (CSV) or flush and close its writer (TensorBoard)."""
        if self.logger is None:
            return
        experiment = self.logger.experiment
        if self.kind == "csv":
            for fh in experiment.files.values():
                fh.close()
            experiment.files.clear()
        else:
            experiment.close()
        self.logger = None
