"""Runs every benchmark, one process each, and writes one summary table.

Usage: python benchmarks/run_all.py [--out docs/benchmarks] [--quick] [--only NAME ...]

Writes ``OUT/summary.md`` (Markdown table) and ``OUT/summary.json`` (the records each script
wrote with ``--json``) and prints the table; with ``--only`` the records of those benchmarks
replace theirs in an existing summary. ``--quick`` runs tiny sizes, to check that the
scripts work; its figures mean nothing. Each figure is one run's ratio of ours to a reference
on the same machine, measured in the same process.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

# name -> (script, full arguments, quick arguments)
BENCHMARKS = {
    "pixel_decoder": ("pixel_decoder.py", [], ["--points", "20000", "--repeats", "1"]),
    "pica_frame": ("pica_frame.py", [], ["--size", "64", "--repeats", "1", "--config", "small"]),
    "pica_frame_1024": ("pica_frame.py", ["--size", "1024", "--repeats", "5"],
                        ["--size", "48", "--repeats", "1", "--config", "small"]),
    "synth_default": ("synth_default.py", [],
                      ["--cameras", "2", "--size", "32", "--frames", "1"]),
    "pva_field": ("pva_field.py", [],
                  ["--rays", "64", "--samples", "16", "--repeats", "1", "--hidden", "8",
                   "--no-compile"]),
    "pva_memory": ("pva_memory.py", [], ["--rays", "64", "--samples", "8,16"]),
    "pica_step": ("train_step.py", ["--method", "pica"],
                  ["--method", "pica", "--steps", "1", "--warmup", "1", "--size", "32"]),
    "pva_step": ("train_step.py", ["--method", "pva"],
                 ["--method", "pva", "--steps", "1", "--warmup", "1", "--size", "32",
                  "--fit", "--hidden", "8", "--views", "1", "--samples", "8"]),
}


def _fmt(v, unit=""):
    if v is None:
        return "-"
    return f"{v:.3g}{unit}"


def markdown(records: list[dict]) -> str:
    rows = ["| benchmark | what | ours | reference | ratio | target |",
            "|---|---|---|---|---|---|"]
    for r in records:
        if "error" in r:
            rows.append(f"| {r['name']} | failed: {r['error']} | - | - | - | - |")
            continue
        u = f" {r['unit']}"
        rows.append(f"| {r['name']} | {r['what']} | {_fmt(r['ours'], u)} | "
                    f"{_fmt(r['reference'], u)} | "
                    f"{_fmt(r['ratio'], 'x') if r['ratio'] is not None else '-'} | "
                    f"{r.get('target') or '-'} |")
        if r.get("shares"):
            shares = ", ".join(f"{k} {100 * v:.0f}%" for k, v in r["shares"].items())
            rows[-1] = rows[-1].replace(f"| {r['what']} |", f"| {r['what']} ({shares}) |")
    return "\n".join(rows) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(HERE.parent / "docs" / "benchmarks"))
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", nargs="+", choices=sorted(BENCHMARKS), default=None)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    records, failed = [], False
    for name in args.only or BENCHMARKS:
        script, full, quick = BENCHMARKS[name]
        with tempfile.TemporaryDirectory() as tmp:
            result = Path(tmp) / "result.json"
            extra = ["--out", tmp] if name == "synth_default" else []
            cmd = [sys.executable, str(HERE / script), "--json", str(result), *extra,
                   *(quick if args.quick else full)]
            print(f"== {name}: {' '.join(cmd[1:])}", flush=True)
            t0 = time.perf_counter()
            done = subprocess.run(cmd, cwd=HERE)
            if done.returncode != 0 or not result.exists():
                failed = True
                records.append({"name": name, "benchmark": name,
                                "error": f"exit {done.returncode}"})
                continue
            recs = json.loads(result.read_text())
            for rec in recs if isinstance(recs, list) else [recs]:
                rec["wall_s"] = time.perf_counter() - t0
                rec["benchmark"] = name
                records.append(rec)
    if args.only and (out / "summary.json").exists():   # replace those records, keep the rest
        fresh = {r["benchmark"] for r in records}
        merged = []
        for old in json.loads((out / "summary.json").read_text()):
            which = old.get("benchmark", old["name"])
            if which not in fresh:
                merged.append(old)
            elif not any(r.get("benchmark") == which for r in merged):
                merged += [r for r in records if r["benchmark"] == which]
        merged += [r for r in records if r not in merged]
        records = merged
    table = markdown(records)
    (out / "summary.md").write_text(table)
    (out / "summary.json").write_text(json.dumps(records, indent=1))
    print(table)
    print(f"wrote {out / 'summary.md'} and {out / 'summary.json'}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
