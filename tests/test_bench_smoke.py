"""`kinema bench --smoke`: every benchmark row runs at tiny sizes and reports a finite,
positive figure (how fast is never checked here; speed lives in benchmarks/)."""

from __future__ import annotations

import json

from benchmarks.__main__ import load_all, main
from benchmarks.runner import registered


def test_bench_smoke_every_row_finite(tmp_path, capsys):
    out = tmp_path / "bench.json"
    code = main(["--smoke", "--device", "cpu", "--json", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err[-3000:]
    data = json.loads(out.read_text())
    load_all()
    groups = {g for g, _ in registered()}
    assert {"peaks", "particles"} <= groups
    assert groups <= {r["group"] for r in data["rows"]}  # every registered group made rows
    for r in data["rows"]:
        assert r["seconds"] > 0, r
    assert "fused particle step" in captured.out
