"""`bench --memory` writes its samples and stage marks as the run goes (studies.bench_memory: a 30-day run stopped
before its end leaves what it reached), the same rows as the record it returns at the end."""

from __future__ import annotations

import json

from rapins_grav.studies import bench_memory as bmem
from rapins_grav.studies import benchmark as bm


def test_the_trace_holds_the_records_rows_as_they_came(tmp_path):
    trace = tmp_path / "m.trace.jsonl"
    r = bmem.measure_memory(bm.SCENARIOS / "paper_damped.toml", ["duration_h=0.5"], interval_s=0.2, trace=trace)
    assert r["status"] == "ok"
    rows = [json.loads(line) for line in trace.read_text().splitlines()]
    assert [x[1:] for x in rows if x[0] == "mark"] == r["marks"] and r["marks"]
    assert [x[1:] for x in rows if x[0] == "sample"] == r["samples"]
    assert r["peak_bytes"] >= max(s[2] for s in r["samples"]) and r["peak_bytes"] >= r["peak_self_bytes"]
