"""`./omniguide bench` (omniguide_cli.bench), no benchmark run: where a run's JSON, its manifest and
RESULTS.md go."""
from __future__ import annotations

import argparse
import json

from omniguide_cli import bench


def test_a_relative_out_is_one_directory_for_the_benchmarks_json_and_the_report(tmp_path, monkeypatch):
    # The benchmarks run in benchmarks/ (run_one's cwd) and write --json there; the manifest and
    # RESULTS.md are read from the caller's directory. A relative --out once split them: the JSON
    # under benchmarks/runs/..., a RESULTS.md of "No results" here.
    seen = []

    def fake_run_one(name, out, quick, duration_s=None):
        seen.append(out)
        (out / f"{name}.json").write_text("{}")
        return 0, 0.0

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(bench, "run_one", fake_run_one)
    monkeypatch.setattr(bench, "render_results", lambda out: f"results of {sorted(p.name for p in out.iterdir())}\n")
    args = argparse.Namespace(names=["physics"], quick=True, duration=None, out="rel", report_only=False)
    assert bench.run_bench(args, []) == 0
    assert seen == [tmp_path / "rel"] and seen[0].is_absolute()
    assert (tmp_path / "rel" / "RESULTS.md").read_text() == "results of ['bench_run.json', 'physics.json']\n"
    manifest = json.loads((tmp_path / "rel" / bench.MANIFEST).read_text())
    assert manifest["benchmarks"]["physics"]["exit_code"] == 0
