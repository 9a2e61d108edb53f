"""The bench's `make demo` row names its two references so that neither can be taken for the other, and divides
the demo's wall time by each (the synthetic chain's bare loop, the online solver's floor on the demo's graph)."""

from __future__ import annotations

from rapins_grav.studies.benchmark import demo_row


def test_demo_row_states_both_references_and_both_ratios():
    dm = {"seconds": 12.0, "epochs": 1441, "loop_seconds": 0.2594, "breakdown": {"online": 4.94}}
    fl = {"bare_ms_per_epoch": 1.62, "updates": 1672}
    name, rate, ref = demo_row(dm, fl, {"ms_per_epoch": 0.18}, 0.7)
    assert "1441 epochs" in name and rate == "12.00 s wall, load 0.7"
    chain, own = ref.split("; ")[:2]
    assert chain.startswith("demo / synthetic-chain bare loop 46.3 ") and "0.18 ms/epoch x 1441 = 0.26 s" in chain
    assert own.startswith("demo / online solver's engine floor on the demo's own graph 5.1 ")   # 12 / 2.334
    assert "1672 updates replayed bare: 1.62 ms/epoch x 1441 = 2.33 s" in own
    assert ref.endswith("online 4.94")
