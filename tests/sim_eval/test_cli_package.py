"""The CLI package: bench subcommands with their own flags, and the library
functions the command modules call instead of holding the logic."""
import json

import pytest

from sim_eval.cli import build_parser, main


def test_bench_subcommands_have_their_own_flags(capsys):
    p = build_parser()
    assert p.parse_args(["bench", "model"]).frames == 30
    assert p.parse_args(["bench", "render"]).frames == 200
    a = p.parse_args(["bench", "dataset", "--n", "4", "--workers", "2"])
    assert (a.n, a.workers, a.resolution) == (4, 2, "640x360")
    assert p.parse_args(["bench", "remote"]).calls == 60
    with pytest.raises(SystemExit) as exc:
        p.parse_args(["bench", "render", "--calls", "3"])     # remote's flag, not render's
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--calls" in err


def test_bench_loop_workers_list_is_checked_in_one_line(capsys):
    assert main(["bench", "loop", "--workers", "1,x"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--workers '1,x'" in err


def test_config_with_overrides_puts_file_then_flags_on_the_preset(tmp_path):
    from policies.gennav.config import config_with_overrides, preset
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"train": {"epochs": 7, "seed": 3}}))
    cfg = config_with_overrides("gennav", f, {"train": {"epochs": 2}})
    assert (cfg.train.epochs, cfg.train.seed) == (2, 3)
    assert config_with_overrides("gennav-paper") == preset("gennav-paper")


def test_export_summary_line():
    from sim_eval.dataset import format_export_summary
    line = format_export_summary({"n": 3, "split": "val", "types": {"no-target": 1, "single-target": 2},
                                  "out": "d", "seconds": 1.25, "samples_per_s": 2.4,
                                  "check": {"ms_per_sample": 0.5}})
    assert line == ("wrote 3 val samples (no-target: 1, single-target: 2) to d in 1.2 s (2.4 samples/s); "
                    "COCO annotations checked against the gt PNGs (0.5 ms/sample)")


def test_run_info_of_eval_and_run(tmp_path):
    from sim_eval.report.runs import read_run_info, write_closed_run_info, write_open_run_info
    write_open_run_info(tmp_path / "ev", "oracle", None, split="test", n=4, seed=1)
    info, _ = read_run_info(tmp_path / "ev")
    assert info["kind"] == "open-loop" and info["expected_rows"] == 4 and info["source"]["seed"] == 1
    write_closed_run_info(tmp_path / "rn", "smoke", "oracle", None, 2, 2)
    info, _ = read_run_info(tmp_path / "rn")
    assert info["kind"] == "closed-loop" and info["suite"].endswith("smoke.yaml") and info["draws"] is None
