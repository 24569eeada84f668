"""The README's "Evaluate your own model" example runs as written."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Evaluate your own model", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_plugin_example_runs_as_written(tmp_path):
    code = readme_example()
    assert "register_policy" in code and "run_suite" in code
    env = dict(os.environ, HF_HUB_OFFLINE="1", PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "policy centre-box: ok" in out.stdout
    assert re.search(r"msIoU \d+\.\d, goal reach", out.stdout)
    for d in ("runs/centre-box-eval", "runs/centre-box-run"):
        assert (tmp_path / d / "results.jsonl").exists() and (tmp_path / d / "run.json").exists()
