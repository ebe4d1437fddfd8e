"""The report's figures explain themselves (checked with matplotlib's own API), and the report is
one document in markdown and self-contained HTML (every figure in both)."""
import base64
import re

import matplotlib
import numpy as np

matplotlib.use("Agg")

from hitl.config import HitlConfig  # noqa: E402
from hitl.runs import NOPREF, run_name  # noqa: E402
from studies.report import heatmap_figure, text_colour  # noqa: E402
from studies.ten_users.config import StudyConfig  # noqa: E402
from studies.ten_users.evaluate import Evaluation  # noqa: E402
from studies.ten_users.report import figure_names, report_figures, write_report  # noqa: E402

USERS, NUMS, SEEDS = ["Ada", "Ben", "Eve"], [1, 7], [0, 1]


def synthetic():
    """An Evaluation with made-up numbers, the writing and the training curves it was made of."""
    rng = np.random.default_rng(0)
    t3 = {(u, d): float(rng.uniform(50, 400)) for u in USERS + [NOPREF] for d in NUMS}
    inter = rng.uniform(100, 500, (3, 3))
    ev = Evaluation(
        names=USERS, nums=NUMS, seeds=SEEDS, n=32, t3=t3, t3_headers=["Digit", *USERS, "Without Preference Network"],
        t3_rows=[[d, *[t3[(u, d)] for u in USERS + [NOPREF]]] for d in NUMS],
        kid_rows=[[d, 0.1, 0.2, 0.3, 0.4] for d in NUMS],
        nopref_best=1, inter_user=inter, perm={"ratio": 1.5, "p_value": 0.01, "null_mean": 1.0, "null_95": 1.1,
                                               "permutations": 100},
        inter_mean=300.0, intra_mean=200.0, per_numeral=[[d, 300.0, 200.0, 1.5] for d in NUMS],
        win_nopref={u: 0.8 for u in USERS}, win_matrix=np.full((3, 3), 0.6), grades={u: "Good" for u in USERS},
        survey_counts={"Poor": 0, "Fair": 0, "Good": 3}, h_acc={u: 0.7 for u in USERS},
        efficiency={"answers": [10, 20, 30, 40, 50], "random": [0.5, 0.55, 0.6, 0.62, 0.64],
                    "active": [0.5, 0.58, 0.63, 0.66, 0.7], "cases": ["Ada/1"]})
    images = {run_name(u, d, s): rng.uniform(0, 1, (32, 1, 28, 28)).astype(np.float32)
              for u in USERS + [""] for d in NUMS for s in SEEDS}
    curve = {"d_real": list(rng.uniform(0, 1, 20)), "d_fake": list(rng.uniform(0, 1, 20)),
             "h_accuracy": [(i, 0.6) for i in (12, 14, 16, 18)]}
    meta = {"curves": [curve, curve], "seconds": [1.0, 1.0], "answers": {f"{u}/{d}/s{s}": 8 for u in USERS
                                                                       for d in NUMS for s in SEEDS}}
    return ev, images, meta


def check_explained(fig, name):
    """Every shown axis labelled, every colour bar labelled, every title inside the canvas."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    canvas = fig.bbox
    for ax in fig.axes:
        if not ax.axison:
            continue
        colour_bar = ax.get_label() == "<colorbar>"
        if colour_bar:
            assert ax.get_ylabel().strip(), f"{name}: a colour bar without a label"
        else:
            assert ax.get_xlabel().strip() and ax.get_ylabel().strip(), f"{name}: an axis without a label"
        for title in (ax.title, ax._left_title, ax._right_title):
            if title.get_text():
                box = title.get_window_extent(renderer)
                assert box.x0 >= canvas.x0 - 0.5 and box.x1 <= canvas.x1 + 0.5 and box.y1 <= canvas.y1 + 0.5, (
                    f"{name}: the title {title.get_text()!r} leaves the canvas")
    if fig._suptitle is not None:
        box = fig._suptitle.get_window_extent(renderer)
        assert box.x0 >= canvas.x0 - 0.5 and box.x1 <= canvas.x1 + 0.5 and box.y1 <= canvas.y1 + 0.5, name
    titles = [ax.title.get_text() for ax in fig.axes if ax.title.get_text()]
    titles += [fig._suptitle.get_text()] if fig._suptitle is not None else []
    assert titles, f"{name}: no title"
    return titles


def test_every_figure_of_the_report_is_labelled_and_titled_inside():
    import matplotlib.pyplot as plt

    ev, images, meta = synthetic()
    figs = list(report_figures(ev, images, meta))
    assert [n for n, _ in figs] == figure_names(ev, meta)
    assert {"divergence.png", "preference_curve.png", "query_efficiency.png", "samples/Ada.png"} <= {n for n, _ in figs}
    for name, fig in figs:
        titles = check_explained(fig, name)
        if name.startswith("samples/"):  # one panel: its name once, not twice
            who = name.split("/")[1][:-4]
            assert sum(who in t for t in titles) == 1, (name, titles)
            assert all(not ax.title.get_text() for ax in fig.axes)
        plt.close(fig)


def test_cell_text_is_black_on_light_cells_and_white_on_dark_ones():
    assert text_colour((1.0, 1.0, 1.0, 1.0)) == "black" and text_colour((0.0, 0.0, 0.0, 1.0)) == "white"
    assert text_colour((1.0, 1.0, 0.0, 1.0)) == "black"  # yellow, viridis' top
    assert text_colour((0.0, 0.0, 1.0, 1.0)) == "white"  # blue: luminance 0.0722
    # at the threshold (luminance 0.179): a grey of linear value 0.179 is black's, just below it white's
    grey = lambda lin: (1.055 * lin ** (1 / 2.4) - 0.055,) * 3  # noqa: E731 - sRGB of a linear value
    assert text_colour(grey(0.1795)) == "black" and text_colour(grey(0.1785)) == "white"
    m = np.array([[0.0, 10.0], [5.0, 10.0]])
    fig = heatmap_figure(m, ["a", "b"], "t", "x", "y", "FID")
    colours = {t.get_text(): t.get_color() for t in fig.axes[0].texts}
    assert colours["0"] == "white" and colours["10"] == "black"  # viridis: dark purple at 0, yellow at 10


def test_the_report_is_one_document_in_markdown_and_self_contained_html(tmp_path):
    ev, images, meta = synthetic()
    study = StudyConfig(users=",".join(USERS), numerals="1,7", samples=32)
    from oracles import load_panel

    users = [u for u in load_panel() if u.name in USERS]
    cost = {"cpu_seconds": {"training_by_part": {"discriminator": 10.0, "preference": 5.0, "preference: fit": 4.0,
                                                 "preference: gather": 1.0},
                             "groups_besides_training": 3.0, "evaluation": 2.0},
            "wall_seconds": {"training": 20.0, "evaluation": 3.0},
            "memory": {"training_worker_peak_bytes": 2_000_000_000, "training_at_once_bound_bytes": 4_000_000_000,
                       "study_process_peak_bytes": 1_000_000_000}}
    findings = write_report(study, HitlConfig(T=20, H=10), ev, images, meta, tmp_path, users=users, cost=cost)
    md = (tmp_path / "report.md").read_text()
    page = (tmp_path / "report.html").read_text()
    for name in figure_names(ev, meta):  # every figure, in both
        assert f"]({name})" in md, name
        assert f"<code>{name}</code>" in page, name
    shown = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(shown) == len(figure_names(ev, meta))
    assert {base64.b64decode(s) for s in shown} == {(tmp_path / n).read_bytes() for n in figure_names(ev, meta)}
    assert not re.search(r'(src|href)="(?!data:|#)', page)  # nothing fetched: inline figures, in-page links only
    assert "15 CPU-seconds" not in md and "20 CPU-seconds of user time: training 15" in md  # sub-parts not twice
    assert "the groups' final samples, H's agreement and setup 3, evaluation 2" in md
    assert "H's training 4" in md and "2.00 GB" in md and "disk" in findings["cost"]
    assert "print-like, upright glyphs" in page  # Ada's taste, in her section
    assert md.count("### ") == len(USERS) + 1
