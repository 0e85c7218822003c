#!/usr/bin/env python3
"""Leave-one-seed-out over ``tools/eval_family.py`` runs of one parameter's values.

Each run is the ``--json`` of ``eval_family.py`` with one value of the parameter (the
same seeds, set by ``--config``). Scored by the final horizontal error as % of path;
the all-in choice is the value with the lowest mean over every seed, the
leave-one-out (LOO) mean scores each seed with the value chosen on the others
(``broad_loo.leave_one_out``, ties to the default). Use development seeds only:

    python tools/eval_family.py --set dev --seeds 0-79 --kind chair,wheeled \\
        --config tau005.toml --json tau005.json     # one per value
    python tools/family_loo.py --default 0.02 0.005=tau005.json 0.02=tau02.json 0.05=tau05.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

try:
    from broad_loo import leave_one_out
except ModuleNotFoundError:  # imported as tools.family_loo
    from tools.broad_loo import leave_one_out


def load_table(runs: Sequence[str]) -> dict[float, dict[str, float]]:
    """``value=path`` pairs → {value: {seed: final % of path}} over the seeds all share."""
    table: dict[float, dict[str, float]] = {}
    for item in runs:
        value, sep, path = item.partition("=")
        if not sep:
            raise SystemExit(f"{item!r}: expected VALUE=RUN.json")
        records = json.loads(Path(path).read_text(encoding="utf-8"))["runs"]
        table[float(value)] = {
            str(r["seed"]): (math.nan if r["final_pct"] is None else float(r["final_pct"]))
            for r in records
        }
    common = set.intersection(*(set(s) for s in table.values()))
    return {v: {s: x for s, x in scores.items() if s in common} for v, scores in table.items()}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--default", type=float, required=True, help="the default value")
    ap.add_argument("runs", nargs="+", metavar="VALUE=RUN.json")
    args = ap.parse_args(argv)
    table = load_table(args.runs)
    seeds = sorted(next(iter(table.values())), key=int)
    r = leave_one_out(table, seeds, args.default)
    picks: dict[float, int] = {}
    for v in r.chosen.values():
        picks[v] = picks.get(v, 0) + 1
    print(f"{len(seeds)} seeds; mean final % of path per value:")
    for v, scores in table.items():
        print(f"  {v:g}: {math.fsum(scores[s] for s in seeds) / len(seeds):.3f}")
    print(f"all-in: {r.all_in_value:g} ({r.all_in_mean:.3f}); LOO mean {r.loo_mean:.3f}")
    print("chosen in the folds: " + ", ".join(f"{v:g} × {n}" for v, n in sorted(picks.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
