"""The training loop both strokes studies run: Algorithm 1 of papers 001 and 002, one stroke type
at a time, evaluated at checkpoints.

* :class:`PrefixWriter` and :func:`make_robot`: the robot, a writer for any number of points;
* :func:`stage_points` and :func:`stages`: when the written strokes are evaluated, and which of
  those evaluations are the papers' early, middle and final stages;
* :class:`Selection`: which generator a study keeps (the lowest validation FID among the varied
  enough, over checkpoints, G and its average, and sampling temperatures; or the last);
* :func:`train_stroke_type`: one learner (:mod:`hitl.strokes`) trained on one type: per epoch
  ``g_steps`` g-steps and ``d_steps`` d-steps on real strokes drawn from the bench, the written
  strokes of G (and of its moving average) scored at every checkpoint: the validation FID that
  selection reads, and the held-out FID and judge accuracy the report gives;
* :func:`train_types`: every type in order under one progress bar.
"""
from __future__ import annotations

import copy
import time

import numpy as np
import torch

from sim.config import ConfigError
from sim.seeding import stream_seed, torch_generator
from sim.writers import make_writer
from studies.strokes.bench import StrokeBench

HISTORY = ("iteration", "d_loss", "d_real", "d_fake", "reward")  # history.csv's columns, per epoch


class PrefixWriter:
    """The robot: writes ``[B, n, 3]`` for any ``n`` (one writer per length, made on first use, so
    the arm writer's point-count check stays intact); returns the writer's ``WriteResult``."""

    def __init__(self, name: str, **kwargs):
        self.name = name
        self.kwargs = kwargs
        self.writers = {}

    def __call__(self, xi):
        n = int(np.asarray(xi).shape[1])
        if n not in self.writers:
            self.writers[n] = make_writer(self.name, n_points=n, **self.kwargs)
        return self.writers[n].write(xi)

    def close(self):
        for w in self.writers.values():
            w.close()
        self.writers.clear()


def make_robot(writer: str, arm: str = "three_dof", probe_points: int = 1) -> PrefixWriter:
    """The fast writer, or a pybullet arm by name (``sim.arm``: paper 001's ``writer4``, paper
    002's ``three_dof`` with its closed-form IK, eqs. 5-8); an arm writes one stroke of
    ``probe_points`` points at once, so that a missing arm fails now, not mid-training."""
    if writer == "fast":
        return PrefixWriter("fast")
    try:
        from sim.arm import ArmWriter  # noqa: F401  (pybullet, and the arm's module)
        from sim.kinematics import ThreeDofArm  # noqa: F401
    except ImportError as exc:
        raise ConfigError(f"writer 'arm' needs sim.arm and sim.kinematics: {exc}") from None
    robot = PrefixWriter("arm", arm=arm)
    robot(np.full((1, probe_points, 3), 14.0, np.float32))
    return robot


def stage_points(epochs: int, checkpoints: int) -> list[int]:
    """Iterations at which the written strokes are evaluated: 0 and ``checkpoints`` even steps."""
    return sorted({0, *[int(round(epochs * (i + 1) / checkpoints)) for i in range(checkpoints)]})


def stages(epochs: int, checkpoints: int) -> dict[str, int]:
    """Early, middle and final stage (papers' Figs. 4 and 6): the first checkpoint after the
    start, the one nearest half-way, the last."""
    pts = [p for p in stage_points(epochs, checkpoints) if p > 0]
    if not pts:
        return {"early": 0, "middle": 0, "final": 0}
    mid = min(pts, key=lambda p: abs(p - epochs / 2))
    return {"early": pts[0], "middle": mid, "final": pts[-1]}


SELECTIONS = ("validation", "final")


class Selection:
    """Which generator a study keeps: model selection on the validation split.

    A candidate is a checkpoint's generator (G, or its moving average when the learner keeps
    one) sampled at one of the study's temperatures (1: the policy as trained).
    ``"validation"``: the candidate with the lowest validation FID among those whose validation
    strokes are at least ``min_variety`` as varied as the validation real strokes (the goal's
    0.7; 0: FID alone); when none is, the lowest validation FID of all (the first on a tie).
    ``"final"``: the papers' choice, the last epoch's generator (its moving average when there
    is one) at temperature 1.  :meth:`offer` sees a candidate's validation FID and variety
    (:meth:`StrokeBench.validate`) and nothing else, so the held-out strokes cannot sway the
    choice; it keeps the ``payload`` (the candidate's written strokes) of the one chosen, and
    what ``snapshot()`` returns (its weights), called only for a candidate that becomes the best
    of a slot, so that the kept generator can write more strokes after training."""

    def __init__(self, mode: str, last_iteration: int, averaged: bool, min_variety: float = 0.0):
        if mode not in SELECTIONS:
            raise ConfigError(f"select must be one of {', '.join(SELECTIONS)}; got {mode!r}")
        self.mode, self.last, self.final_label = mode, last_iteration, "EMA" if averaged else "G"
        self.min_variety = min_variety
        # "varied" / "any" -> (validation FID, iteration, generator, temperature, variety, payload, snapshot)
        self.best = {}

    def offer(self, iteration: int, generator: str, val_fid: float, val_variety: float, payload=None,
              temperature: float = 1.0, snapshot=None) -> None:
        if self.mode == "final":
            won = ["any"] if iteration == self.last and generator == self.final_label and temperature == 1.0 else []
        else:
            slots = ["any"] + (["varied"] if val_variety >= self.min_variety else [])
            won = [slot for slot in slots if slot not in self.best or val_fid < self.best[slot][0]]
        if won:  # one snapshot, whichever slots the candidate takes
            cand = (val_fid, iteration, generator, temperature, val_variety, payload,
                    None if snapshot is None else snapshot())
            self.best.update(dict.fromkeys(won, cand))

    def _kept(self) -> tuple:
        return self.best.get("varied", self.best["any"])

    @property
    def chosen(self) -> dict:
        val, it, label, temperature, variety, *_ = self._kept()
        return {"iteration": it, "generator": label, "temperature": temperature, "val_fid": val,
                "val_variety": variety}

    @property
    def kept(self):
        return self._kept()[5]

    @property
    def kept_snapshot(self):
        """What ``snapshot()`` returned for the kept candidate (``None`` when none was given)."""
        return self._kept()[6]


def validation_scores(cfg, bench: StrokeBench, name: str, learner, net, temperature: float) -> dict:
    """A candidate's validation FID and variety (:meth:`StrokeBench.validate` against
    ``cfg.select_reference``'s real strokes), the means over ``cfg.val_draws`` sets of strokes it
    writes (each ``cfg.val_strokes`` strokes, 0: the validation split's size; every checkpoint
    drawing the same noise: stream ``"validation"``, then ``("validation", k)``).  One set's FID
    is noisy at 100 strokes, and the lowest of many noisy candidates is picked for its luck as
    much as for its strokes; more sets, more strokes or more real strokes average that luck out."""
    draws, n = [], cfg.val_strokes or bench.n_validation(name)
    for k in range(cfg.val_draws):
        gen = torch_generator(cfg.seed, name, "validation", *((k,) if k else ()))
        draws.append(bench.validate(name, learner.generate(n, net=net, temperature=temperature, gen=gen).images,
                                    cfg.select_reference))
    return {key: float(np.mean([d[key] for d in draws])) for key in ("fid", "variety")}


def train_stroke_type(cfg, bench: StrokeBench, name: str, make_learner, bar=None, measures=None) -> dict:
    """Algorithm 1 (papers 001 and 002) for the stroke type ``name``, evaluated at the checkpoints.

    ``make_learner(seed)`` builds the learner (a :class:`hitl.strokes.adversarial.AdversarialLearner`)
    from its seed; ``cfg`` is a :class:`~studies.strokes.config.StrokeStudyConfig`.  Every random
    stream is :func:`sim.seeding.stream_seed`'s of ``(cfg.seed, name, role)``, so a type's numbers
    are the same whether or not the other types are run.  At every checkpoint each of the
    learner's generators (G and its moving average) writes the same noise at each of
    ``cfg.temperature_list``'s sampling temperatures: strokes for the validation FID and variety
    (stream ``"validation"``), which :class:`Selection` reads, and ``cfg.n_eval`` strokes (stream
    ``"evaluation"``) scored against the held-out real strokes for the report
    (:meth:`StrokeBench.evaluate`, and ``measures(learner, net)``'s entries, if given).  The
    held-out strokes are written at temperature 1 (the curves), at the start and the stages
    (their figures), and, with ``cfg.evaluate_all``, everywhere; a candidate kept where they were
    not gets its scores from :func:`kept_sets`, which writes the same strokes again.  Nothing
    here is random beyond its own stream, so this changes no number but the blanks.

    Returns the type's history (per epoch), checkpoints (one row per checkpoint, generator and
    temperature), ``chosen`` (the kept generator's iteration, name, temperature and validation
    FID) and its strokes
    ``kept`` (:class:`~hitl.strokes.adversarial.Written`), the strokes of the kept generator's
    kind at each stage (``stages``) and ``final`` (the last epoch's), and ``reference``, the seed
    of the held-out strokes it was scored against."""
    learner = make_learner(stream_seed(cfg.seed, name, "learner"))
    imitation = None  # behaviour cloning first (ours; cfg.imitation_for(name) steps, 0 = the papers)
    if cfg.imitation or cfg.imitation_weight:
        imitation = learner.imitate(bench.demonstrations(name, learner.n_points), cfg.imitation_for(name),
                                    cfg.imitation_lr, cfg.imitation_schedule)
    real = torch.as_tensor(bench.real(name))
    pick = torch_generator(cfg.seed, name, "real batches")  # which real images each d-step sees

    def d_step() -> dict:
        return learner.d_step(real[torch.randint(len(real), (cfg.N,), generator=pick)])

    for _ in range(cfg.d_pretrain):  # D first learns the (cloned) G's strokes, so that the first
        # g-steps' rewards say something (SeqGAN's pre-training of D; an option: with a D at chance
        # the normalised advantage walks G off its cloned start, but this measured no better, results/ablations/)
        d_step()
    reference = stream_seed(cfg.seed, name, "reference strokes")  # FID's held-out strokes, when fewer
    epochs = cfg.epochs_for(name)
    marks = set(stage_points(epochs, cfg.checkpoints))
    at = stages(epochs, cfg.checkpoints)
    every_temperature = {0, *at.values()}  # held-out scores at each temperature here (the stages' figures)
    select = Selection(cfg.select, epochs, "EMA" in learner.generators(), cfg.select_variety)
    hist = {k: [] for k in HISTORY}
    checks, staged = [], {}
    t0 = time.time()
    for it in range(epochs + 1):
        if it in marks:
            for label, net in learner.generators().items():
                extra = measures(learner, net) if measures else {}
                for temperature in cfg.temperature_list:
                    val_scores = validation_scores(cfg, bench, name, learner, net, temperature)
                    written, held_out = None, UNSCORED
                    if cfg.evaluate_all or temperature == 1.0 or it in every_temperature:
                        written = learner.generate(cfg.n_eval, net=net, temperature=temperature,
                                                   gen=torch_generator(cfg.seed, name, "evaluation"))
                        held_out = bench.evaluate(name, written.images, seed=reference)
                    row = {"iteration": it, "generator": label, "temperature": temperature,
                           "val_fid": val_scores["fid"], "val_variety": val_scores["variety"], **held_out, **extra}
                    checks.append(row)
                    select.offer(it, label, val_scores["fid"], val_scores["variety"], written, temperature,
                                 snapshot=lambda n=net: {k: v.detach().clone() for k, v in n.state_dict().items()})
                    if it in at.values():
                        staged[it, label, temperature] = written
        if it == epochs:
            break
        for _ in range(cfg.g_steps):
            g = learner.g_step()
        for _ in range(cfg.d_steps):
            d = d_step()
        hist["iteration"].append(it + 1)
        for k, v in {**g, **d}.items():
            if k in hist:
                hist[k].append(v)
        if bar is not None:
            bar.update(1)
    chosen = select.chosen
    written = {s: staged[it, chosen["generator"], chosen["temperature"]] for s, it in at.items()}
    kept, sets = kept_sets(cfg, bench, name, learner, select, reference)
    if select.kept is None:  # a candidate scored on validation only: its held-out scores are its first set's
        next(x for x in checks if (x["iteration"], x["generator"], x["temperature"]) ==
             (chosen["iteration"], chosen["generator"], chosen["temperature"])).update(sets[0])
    return {"name": name, "epochs": epochs, "history": hist, "checkpoints": checks, "stage_at": at,
            "stages": written, "final": written["final"], "chosen": chosen,
            "kept": kept if select.kept is None else select.kept, "reference": reference, "imitation": imitation,
            "kept_fids": [x["fid"] for x in sets], "seconds": time.time() - t0}


# a candidate's held-out scores where they were not computed (cfg.evaluate_all false; checkpoints.csv's blanks)
UNSCORED = {"fid": float("nan"), "accuracy": float("nan"), "empty": float("nan")}


def kept_sets(cfg, bench: StrokeBench, name: str, learner, select: Selection, reference: int) -> tuple:
    """``cfg.kept_draws`` sets of ``cfg.n_eval`` strokes that the kept generator writes (its
    weights as :class:`Selection` snapshotted them, at its temperature) and their held-out
    scores (:meth:`StrokeBench.evaluate`): the first set from the stream every checkpoint's
    evaluation draws (``"evaluation"``: the kept candidate's own strokes and scores, again),
    then ``("evaluation", k)``.  Returns the first set's strokes and every set's scores.  One
    set's FID is a noisy estimate (the floor is a mean over sets for that reason,
    :meth:`StrokeBench.real_floor`); the mean of these is the same quantity, FID at ``n_eval``
    strokes, with that noise averaged out.  Nothing reads them to decide anything."""
    net = copy.deepcopy(learner.G)
    net.load_state_dict(select.kept_snapshot)
    t = select.chosen["temperature"]
    first, scores = None, []
    for k in range(cfg.kept_draws):
        written = learner.generate(cfg.n_eval, net=net, temperature=t,
                                   gen=torch_generator(cfg.seed, name, "evaluation", *((k,) if k else ())))
        first = written if first is None else first
        scores.append(bench.evaluate(name, written.images, seed=reference))
    return first, scores


def train_types(cfg, train_one, desc: str, close) -> list[dict]:
    """``train_one(name, bar)`` for every stroke type of ``cfg`` in order under one progress bar
    (epochs, with ``cfg.progress``); ``close()`` (the robot) runs whatever happens."""
    bar = progress_bar(cfg, desc)
    try:
        results = []
        for name in cfg.type_list:
            if bar is not None:
                bar.set_postfix_str(name)
            results.append(train_one(name, bar))
        return results
    finally:
        if bar is not None:
            bar.close()
        close()


def progress_bar(cfg, desc: str):
    """The study's progress bar over every type's epochs (``None`` without ``cfg.progress``)."""
    if not cfg.progress:
        return None
    from tqdm import tqdm

    return tqdm(total=sum(cfg.epochs_for(n) for n in cfg.type_list), desc=desc, unit="epoch")
