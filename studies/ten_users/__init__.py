"""``python -m studies.ten_users``: the ten-user experiment of paper 000 (section IV).

Ten oracle users x ten numerals with the preference network, plus the framework without it
(discriminator only), at the paper's scale (``T=800, H=500, S=10, K=10, N=64``; 290 answers per
user and numeral), with a second training seed per run to measure the noise of training itself.
The report (markdown, CSV, PNG) in the output folder holds:

* Table 3: FID of each user's writing against MNIST per numeral, with the without-preference
  column and the smallest of each row in bold; Table 2: the satisfaction survey;
* divergence: FID between users' writing (10x10 per numeral and averaged) against the FID
  between two seeds of one user, with a permutation test;
* each oracle's win rate for its own model against the without-preference model and against
  the other users' models; H's accuracy on held-out comparisons per user;
* sample grids like Fig. 6, learning curves, and query efficiency (H's accuracy against the
  number of answers, random against active pair selection).

Training runs in ``workers`` processes, each a stack of runs trained in lockstep; every process
checkpoints and every answer is in ``comparisons.sqlite``, so an interrupted study continues
where it stopped when started again with the same options.

The modules follow the study's steps:

* ``config``: :class:`StudyConfig` (the study's options) and the learner's settings it implies;
* ``plan``: the runs (users x numerals x seeds), their groups, and a typed :class:`GroupJob` per
  training process;
* ``train``: one group trained (``train_group``, in a worker process or a Ray task) and the
  groups fanned out (``run_training``);
* ``evaluate``: the group results read back and measured (FID, divergence, win rates, survey,
  query efficiency) into an :class:`Evaluation`;
* ``report``: the tables (CSV, markdown), the figures (PNG), ``report.md`` and ``findings.json``;
* ``cli``: ``run_study`` and the command line.
"""
