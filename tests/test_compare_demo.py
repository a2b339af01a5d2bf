"""benchmarks/compare_demo.py, the before/after check of a restructuring, sees what it must."""

from __future__ import annotations

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "compare_demo.py"
spec = importlib.util.spec_from_file_location("compare_demo", SCRIPT)
compare_demo = importlib.util.module_from_spec(spec)
spec.loader.exec_module(compare_demo)


def test_paths_and_clocks_are_left_out_and_numbers_are_not(tmp_path):
    before, after = tmp_path / "before", tmp_path / "after"

    def report(out, created, auc):
        return {
            "created": created,
            "inputs": {"run": {"path": f"{out}/run-narrow", "sha256": created * 2}},
            "passes": [{"metrics": {"auc": auc, "leads": [0.5, None]}}],
        }

    a = compare_demo.normalised(report(before, "12:00", 0.9), before)
    b = compare_demo.normalised(report(after, "13:00", 0.9), after)
    assert compare_demo.differences(a, b) == []
    c = compare_demo.normalised(report(after, "13:00", 0.91), after)
    assert compare_demo.differences(a, c) == [".passes[0].metrics.auc: 0.9 != 0.91"]
    assert compare_demo.differences({"x": 1}, {"x": 1, "y": 2}) == [".y: only in after"]
