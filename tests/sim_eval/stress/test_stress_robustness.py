"""`stress` writes its robustness table and the report draws it."""
import json

import pytest

from policies.base import Policy, Prediction
from policies.registry import make_policy
from sim_eval.cli import main
from sim_eval.report.robustness import REPORT_FILE
from sim_eval.stress.conditions import parse_condition_list
from sim_eval.stress.robustness import run_stress


class BrightFrame(Policy):
    """Says 'no target' when the frame is bright (mean grey > 150), else the oracle's answer from GT."""

    name = "bright-frame"

    def __init__(self):
        self.oracle = make_policy("oracle")
        from policies.base import Requirements
        self.requirements = Requirements(ground_truth=True)

    def _predict(self, obs):
        if obs.rgb.mean() > 150:
            return Prediction(0.0, [])
        return self.oracle.predict(obs)


def test_stress_open_loop_table_and_report(tmp_path):
    conds = parse_condition_list(["brightness:5,gaussian_noise:1", "text_only", "shuffled_image,night:2"])
    table = run_stress(BrightFrame(), tmp_path, conds, split="val", n=4, seed=2, resolution="320x180")
    saved = json.loads((tmp_path / "robustness.json").read_text())
    assert [r["condition"] for r in saved["conditions"]] == ["clean", "brightness:5", "gaussian_noise:1",
                                                            "text_only", "shuffled_image", "night:2"]
    rows = {r["condition"]: r for r in saved["conditions"]}
    assert rows["clean"]["metrics"]["msIoU"] == 100.0
    assert rows["gaussian_noise:1"]["resilience"]["msIoU"] == 1.0           # the oracle path: unchanged
    bright = rows["brightness:5"]
    assert bright["metrics"]["msIoU"] < 100.0                               # declines everything when bright
    assert bright["resilience"]["msIoU"] == pytest.approx(bright["metrics"]["msIoU"] / 100.0, abs=1e-4)
    mean = sum(r["metrics"]["msIoU"] for r in saved["conditions"][1:]) / 5
    assert saved["mean"]["msIoU"] == pytest.approx(mean, abs=1e-3)
    assert saved["mRR"] == saved["mean_resilience"]["msIoU"]
    for c in ("brightness-5", "gaussian_noise-1", "text_only", "clean"):
        run = json.loads((tmp_path / "runs" / c / "run.json").read_text())
        assert run["identity"]["stress"] == ([] if c == "clean" else [rows[c.replace("-", ":")]["condition"]])
    md = (tmp_path / "robustness.md").read_text()
    assert "| brightness:5 |" in md and "mean (stressed)" in md
    doc = (tmp_path / REPORT_FILE).read_text()
    assert doc.count("<figure>") == 6 and 'id="heatmap"' in doc and "data:image/png;base64," in doc
    assert "brightness:5" in doc and table["report"].endswith(REPORT_FILE)
    assert (tmp_path / "robustness_heatmap.png").read_bytes()[:4] == b"\x89PNG"


def test_stress_cli_closed_loop(tmp_path, capsys):
    rc = main(["stress", "--policy", "oracle", "--suite", "smoke", "--episodes", "1", "--conditions", "pixelate:3",
               "--out", str(tmp_path), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["kind"] == "closed-loop" and [r["condition"] for r in out["conditions"]] == ["clean", "pixelate:3"]
    assert out["conditions"][1]["metrics"] == out["conditions"][0]["metrics"]   # the oracle reads GT
    assert (tmp_path / REPORT_FILE).exists()


@pytest.mark.parametrize("argv, message", [
    (["--conditions", "gaussian_noise:9"], "severity must be an integer 1-5"),
    (["--conditions", "wobble"], "unknown stress condition"),
    (["--split", "val", "--conditions", "rolling_latency:2"], "closed loop only"),
])
def test_stress_cli_bad_conditions(argv, message, tmp_path, capsys):
    base = ["stress", "--policy", "oracle", "--out", str(tmp_path / "o")]
    if "--split" not in argv:
        base += ["--suite", "smoke"]
    rc = main(base + argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and message in err and len(err.splitlines()) == 1, err
