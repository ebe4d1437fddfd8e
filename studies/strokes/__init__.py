"""The Chinese-strokes studies: paper 001's GAN calligraphy robot (``python -m studies.strokes.gan``)
and paper 002's LSTM closed-loop writer (``python -m studies.strokes.lstm``).

* :mod:`studies.strokes.gan`, :mod:`studies.strokes.lstm`: each paper's configuration, learner,
  summary columns and report text, and its command line;
* :mod:`studies.strokes.bench`: the real strokes (train / validation / held out), the judge (FID
  features: a stroke-type classifier, not Inception) and the scores;
* :mod:`studies.strokes.measures`: variety, thickness along the stroke, writing direction;
* :mod:`studies.strokes.config`: the settings both studies share and how a config is read;
* :mod:`studies.strokes.training`: the robot, the per-type epoch loop with its checkpoints and
  the model selection on the validation split;
* :mod:`studies.strokes.report`: summary columns, tables, figures, ``report.md``, ``findings.json``;
* :mod:`studies.strokes.cli`: the set-up, the run over the types and the command line.
"""
