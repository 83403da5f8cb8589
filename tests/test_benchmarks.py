"""The benchmark runner works end to end at tiny sizes and writes its summary table (no speed
is asserted here: the figures of a --quick run mean nothing)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.mark.slow
def test_run_all_quick_writes_one_summary(tmp_path):
    done = subprocess.run([sys.executable, str(BENCH / "run_all.py"), "--quick", "--out",
                           str(tmp_path)], capture_output=True, text=True,
                          timeout=3600)   # a hang guard: ~2 min idle, 15+ beside two fits
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    records = json.loads((tmp_path / "summary.json").read_text())
    assert [r["name"] for r in records] == ["pixel_decoder", "pica_frame", "pica_frame",
                                            "synth_default", "pva_field", "pva_memory",
                                            "pica_step", "pva_step"]
    pd = records[0]
    assert pd["ours"] > 0 and pd["reference"] > 0
    assert pd["ratio"] == pytest.approx(pd["reference"] / pd["ours"])
    # the reference is the faster of eager and compiled PyTorch
    assert pd["reference"] == pytest.approx(min(pd["torch_eager_ms"], pd["torch_compiled_ms"]))
    for r in records:   # every record says what it was measured on
        assert r["commit"] and r["machine"] and r["variant"] and r["date"], r["name"]
    for r in records[-2:]:   # the training steps, part by part
        assert r["ours"] > 0 and sum(r["shares"].values()) == pytest.approx(1.0, abs=1e-6)
        assert any(k.startswith("render") for k in r["parts_ms"])
    assert sum(records[1]["shares"].values()) == pytest.approx(1.0, abs=1e-6)
    assert records[1]["size"] != records[2]["size"]
    table = (tmp_path / "summary.md").read_text()
    assert table.startswith("| benchmark |") and table.count("\n") == 2 + len(records)


def test_markdown_reports_a_failed_benchmark():
    sys.path.insert(0, str(BENCH))
    try:
        from run_all import markdown
    finally:
        sys.path.remove(str(BENCH))
    table = markdown([{"name": "x", "error": "exit 1"}])
    assert "| x | failed: exit 1 |" in table
