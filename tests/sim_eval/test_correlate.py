"""`sim-eval correlate`: pairing runs by policy, rank and linear correlation with bootstrap intervals."""
import itertools
import json

import numpy as np
import pytest

from sim_eval.cli import main
from sim_eval.correlate import bootstrap_ci, pair_runs, load_run, pearson, run_correlate, spearman


RUN_NUMBER = itertools.count()


def write_run(root, name, kind, metrics, options=None):
    d = root / f"{name}-{kind}-{next(RUN_NUMBER)}"
    d.mkdir()
    ident = {"policy": name, "kind": kind, "policy_config": {"options": options} if options else {}}
    (d / "run.json").write_text(json.dumps({"policy": name, "kind": kind, "identity": ident}))
    (d / "summary.json").write_text(json.dumps({"policy": name, **metrics}))
    return str(d)


def policy_set(tmp_path, n=6):
    """n policies whose closed-loop reach rises monotonically (not linearly) with msIoU, declines fall with N-acc."""
    dirs = []
    for i in range(n):
        ms = 10.0 + 15 * i
        dirs.append(write_run(tmp_path, "noisy-oracle", "open-loop",
                              {"msIoU": ms, "P@0.2": ms + 5, "accuracy": 50 + i, "N-acc": 90 - 3 * i},
                              {"jitter_px": float(2 * i), "seed": 0}))
        dirs.append(write_run(tmp_path, "noisy-oracle", "closed-loop",
                              {"goal_reach_rate": 100 * (ms / 100) ** 3, "decline_rate": 10.0 * i,
                               "collision_rate": 0.0}, {"jitter_px": float(2 * i), "seed": 0}))
    return dirs


def test_a_known_monotone_relation_correlates_at_one(tmp_path):
    points, rows = run_correlate(policy_set(tmp_path), n_boot=300)
    assert len(points) == 6 and len({p.label for p in points}) == 6
    c = {(r.open_metric, r.closed_metric): r for r in rows}
    reach = c[("msIoU", "goal_reach_rate")]
    assert reach.spearman == pytest.approx(1.0) and reach.spearman_ci == pytest.approx((1.0, 1.0))
    assert 0.9 < reach.pearson < 1.0               # monotone but not linear
    assert c[("N-acc", "decline_rate")].spearman == pytest.approx(-1.0)
    assert c[("msIoU", "collision_rate")].spearman is None      # no spread: undefined


def test_pearson_and_spearman_against_numpy_and_ranks():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=20), rng.normal(size=20)
    assert pearson(x, y) == pytest.approx(np.corrcoef(x, y)[0, 1])
    assert spearman([1, 2, 2, 3], [10, 20, 20, 30]) == pytest.approx(1.0)
    assert spearman(x, y) == pytest.approx(pearson(np.argsort(np.argsort(x)), np.argsort(np.argsort(y))))
    lo, hi = bootstrap_ci(x, x + rng.normal(0, 0.5, 20), pearson, n=500)
    assert 0.5 < lo < hi <= 1.0


def test_runs_pair_by_policy_and_options(tmp_path):
    a = write_run(tmp_path, "oracle", "open-loop", {"msIoU": 100})
    b = write_run(tmp_path, "oracle", "closed-loop", {"goal_reach_rate": 90})
    c = write_run(tmp_path, "gennav", "open-loop", {"msIoU": 40})      # no closed-loop run: left out
    pts = pair_runs([load_run(d) for d in (a, b, c)])
    assert [p.label for p in pts] == ["oracle"]
    assert load_run(write_run(tmp_path, "noisy-oracle", "open-loop", {}, {"flip_p": 0.1, "seed": 0})).label == \
        "noisy-oracle[flip_p=0.1]"


def test_the_cli_prints_a_table_json_and_a_scatter_plot(tmp_path, capsys):
    dirs = policy_set(tmp_path)
    png = tmp_path / "scatter.png"
    assert main(["correlate", *dirs, "--plot", str(png), "--bootstrap", "100"]) == 0
    out = capsys.readouterr().out
    assert "msIoU" in out and "goal_reach_rate" in out and "+1.00 [+1.00, +1.00]" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["correlate", *dirs, "--json", "--bootstrap", "100"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert len(data["policies"]) == 6 and len(data["correlations"]) == 12


def test_user_errors_are_one_line(tmp_path, capsys):
    dirs = policy_set(tmp_path, n=2)
    assert main(["correlate", *dirs]) == 2
    err = capsys.readouterr().err
    assert "at least 3 policies" in err and len(err.strip().splitlines()) == 1
    assert main(["correlate", str(tmp_path / "nope")]) == 2
    assert "not a run directory" in capsys.readouterr().err


def test_the_report_of_open_and_closed_runs_of_three_policies_draws_the_correlation(tmp_path):
    import sim_eval
    from sim_eval.closed_loop import LoopConfig
    from sim_eval.report.html import build_report
    dirs = []
    samples = sim_eval.benchmark_samples("val", n=3, resolution="320x180")
    for name in ("oracle", "no-target", "lane-ahead"):
        sim_eval.evaluate(name, samples, out=tmp_path / f"{name}-open")
        sim_eval.run_suite("smoke", name, out=tmp_path / f"{name}-closed", episodes=1,
                           loop=LoopConfig(camera_width=320, camera_height=180))
        dirs += [tmp_path / f"{name}-open", tmp_path / f"{name}-closed"]
    page = build_report(dirs, tmp_path / "report.html", quiet=True, gallery_max=1, trajectories_max=1).path.read_text()
    section = page.split('<section id="correlation">', 1)[1].split("</section>", 1)[0]
    assert "3 policies: oracle, no-target, lane-ahead" in section and "<img " in section
    assert "Spearman" in section
    two = build_report(dirs[:4], tmp_path / "two.html", quiet=True, gallery_max=1, trajectories_max=1).path.read_text()
    assert "at least 3 policies; 2 paired here" in two
