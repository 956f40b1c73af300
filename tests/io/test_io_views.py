"""`revertive plot` (PNG + HTML) and `evaluate --html`, the report checked in a headless browser."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers.browser import render, screenshot_ink
from helpers.recordings import smooth_trial
from revertive.cli import app
from revertive.introspection.curves import library_curves
from revertive.io import anomaly_event

runner = CliRunner()


@pytest.fixture(scope="module")
def bumped_dataset(small_library):
    library, lib_dir, ds = small_library
    bumped = smooth_trial(21, events=[anomaly_event(0.9, 1.0, "bump")])
    bumped.X[90:100] += 3.0
    ds.add(bumped, name="bumped", overwrite=True)
    yield library, lib_dir, ds
    ds.remove("bumped")


def test_library_curves_follow_the_monitor(bumped_dataset):
    library, _, ds = bumped_dataset
    curves = library_curves(library, ds, ["s0", "bumped"])
    assert [(c.trial, c.skill) for c in curves] == [("s0", "reach"), ("s0", "grasp"),
                                                    ("bumped", "reach"), ("bumped", "grasp")]
    rec = ds.load("bumped")
    (_, a, b), = [s for s in rec.segments() if s[0] == "grasp"]
    verdicts = library.monitor().run("grasp", rec.X[a:b])
    grasp = curves[3]
    np.testing.assert_array_equal(grasp.log_lik, [v.log_lik for v in verdicts])
    np.testing.assert_array_equal(grasp.anomalous, [v.anomalous for v in verdicts])
    assert grasp.t[0] == 0.0 and grasp.onsets == pytest.approx((0.9 - rec.t[a],))
    assert grasp.n_flags >= 1 and grasp.first_flag is not None


def test_plot_writes_a_png_per_skill_and_a_page(bumped_dataset, tmp_path):
    _, lib_dir, ds = bumped_dataset
    res = runner.invoke(app, ["plot", str(lib_dir), str(ds.path), "--out", str(tmp_path / "p")])
    assert res.exit_code == 0, res.output
    assert "8 executions of 2 skills" in res.output
    import matplotlib.image

    for skill in ("reach", "grasp"):
        img = matplotlib.image.imread(tmp_path / "p" / f"{skill}.png")
        assert img.shape[0] > 300 and np.mean(img[..., :3] < 0.5) > 0.005  # drawn, not blank
    page = (tmp_path / "p" / "curves.html").read_text()
    assert page.count("data:image/png;base64,") == 2
    assert page.count("<tr") == 1 + 8 and page.count("class='flagged'") >= 1
    res = runner.invoke(app, ["plot", str(lib_dir), str(ds.path), "--out", str(tmp_path / "q"),
                              "--trial", "nope"])
    assert res.exit_code == 1 and "nope" in res.output


def test_evaluate_html_report_renders_in_headless_browser(bumped_dataset, tmp_path):
    _, lib_dir, ds = bumped_dataset
    report = tmp_path / "eval.html"
    res = runner.invoke(app, ["evaluate", str(lib_dir), str(ds.path), "--html", str(report),
                              "--tolerance", "0.2"])
    assert res.exit_code == 0, res.output
    page = report.read_text()
    assert "Per skill" in page and "(all)" in page and (tmp_path / "eval_figures" / "grasp.png").is_file()
    counts, _ = render(page, tmp_path)
    # 2 skills + overall in the skill table, 8 executions, two header rows
    assert counts == {"images": "2", "broken": "0", "errors": "0", "rows": str(2 + 3 + 8)}
    ink = screenshot_ink(report, tmp_path)
    assert 0.01 < ink < 0.9, f"screenshot looks blank or black (ink fraction {ink:.3f})"
