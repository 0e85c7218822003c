"""tools/family_loo.py: leave-one-seed-out over eval_family runs, on synthetic runs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

import family_loo


def _run(tmp_path: Path, name: str, pct: dict[int, float | None]) -> str:
    path = tmp_path / f"{name}.json"
    runs = [{"seed": s, "final_pct": p} for s, p in pct.items()]
    path.write_text(json.dumps({"runs": runs}), encoding="utf-8")
    return str(path)


def test_one_seed_that_alone_favours_a_value_is_caught_out(tmp_path, capsys):
    """Value 2 wins all-in only through seed 3; left out, seed 3 gets value 1 and scores
    badly, so the LOO mean is worse than the all-in one. Seeds not in every run are
    dropped."""
    a = _run(tmp_path, "a", {1: 1.0, 2: 1.0, 3: 30.0, 4: 9.0})
    b = _run(tmp_path, "b", {1: 1.5, 2: 1.5, 3: 1.0})
    table = family_loo.load_table([f"1={a}", f"2={b}"])
    assert set(table[1.0]) == {"1", "2", "3"}
    assert family_loo.main(["--default", "1", f"1={a}", f"2={b}"]) == 0
    out = capsys.readouterr().out
    assert "all-in: 2 (1.333)" in out
    assert "LOO mean 11.000" in out
    assert "1 × 1, 2 × 2" in out
