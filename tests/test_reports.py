"""Every JSON report starts with its schema version, its kind and fracrecon's version."""

from __future__ import annotations

import json

from fracrecon import __version__
from fracrecon.reports import SCHEMA

FAST = ("--nh", "3", "--jobs", "1")


def _header_of(report: dict, kind: str) -> None:
    assert list(report)[:3] == ["schema", "kind", "fracrecon"]
    assert report["schema"] == SCHEMA and report["kind"] == kind
    assert report["fracrecon"] == __version__


def test_run_compare_evaluate_and_batch_reports_carry_the_schema(cli, png_pair, tmp_path):
    mesh = tmp_path / "a.stl"
    run = cli("run", *png_pair, "-o", mesh, "--json", "-", "-q", *FAST)
    assert run.exit_code == 0, run.output
    _header_of(json.loads(run.stdout), "run")
    compare = cli("compare", mesh, mesh, "--json", "-", "-q")
    assert compare.exit_code == 0, compare.output
    _header_of(json.loads(compare.stdout), "compare")
    folder = tmp_path / "slices"
    folder.mkdir()
    for k in range(5):  # a full mask to score: the same two slices, alternating
        (folder / f"s{k}.png").write_bytes(png_pair[k % 2].read_bytes())
    evaluate = cli("evaluate", folder, "--keep-every", "2", "--method", "sdf", "--json", "-",
                   "-q", *FAST)  # fmt: skip
    assert evaluate.exit_code == 0, evaluate.output
    _header_of(json.loads(evaluate.stdout), "evaluate")
    out = tmp_path / "batch"
    batch = cli("batch", str(png_pair[0]), "-o", out, "-q", *FAST)
    summary = json.loads((out / "batch.json").read_text())
    _header_of(summary, "batch")
    assert batch.exit_code in (0, 1)  # one PNG is not a stack: a failed job, still a report
