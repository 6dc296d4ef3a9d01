"""Paired comparison of two ``bench/sharing_quality.py --json`` runs of the same cases.

A 60-run count per setting moves by several runs from one sample of ten seeds to the next,
so two clocks are compared run by run: a run is *fixed* where the second succeeds and the
first fails, *lost* the other way round; the exact McNemar test (a binomial test on the
discordant pairs) says how surprising the split is if the two were equally good.

Run: ``python bench/sharing_pairs.py BASE.json[,BASE2.json ...] NEW.json[,NEW2.json ...]``
(``.json.gz`` files too). Also printed: how many paired rows are identical in every field (a
change meant to keep the runs, stop 26).
"""

from __future__ import annotations

import argparse
import gzip
import json
from pathlib import Path

from scipy.stats import binomtest

KEY = ("setting", "seed", "axes", "speed", "auto")


def load_rows(paths: str) -> dict[tuple, dict]:
    """Every row of the comma-separated JSON (or gzipped JSON) files, by case."""
    out: dict[tuple, dict] = {}
    for path in paths.split(","):
        raw = Path(path).read_bytes()
        text = gzip.decompress(raw).decode() if path.endswith(".gz") else raw.decode()
        for row in json.loads(text):
            out[tuple(row[k] for k in KEY)] = row
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("base")
    ap.add_argument("new")
    args = ap.parse_args()
    base_rows, new_rows = load_rows(args.base), load_rows(args.new)
    base = {k: bool(r["success"]) for k, r in base_rows.items()}
    new = {k: bool(r["success"]) for k, r in new_rows.items()}
    keys = sorted(set(base) & set(new), key=str)
    print(f"{len(keys)} paired runs ({len(base) - len(keys)} of base and {len(new) - len(keys)} of new unpaired)")
    print("| setting | base | new | fixed | lost | lost runs |")
    print("|---|---|---|---|---|---|")
    fixed_all = lost_all = 0
    for setting in dict.fromkeys(k[0] for k in keys):
        ks = [k for k in keys if k[0] == setting]
        fixed = [k for k in ks if new[k] and not base[k]]
        lost = [k for k in ks if base[k] and not new[k]]
        fixed_all, lost_all = fixed_all + len(fixed), lost_all + len(lost)
        names = ", ".join(f"{k[1]} {k[2]} x{k[3]}" + (f" auto@{k[4]}" if k[4] is not None else "") for k in lost)
        print(f"| {setting} | {sum(base[k] for k in ks)}/{len(ks)} | {sum(new[k] for k in ks)}/{len(ks)} "
              f"| {len(fixed)} | {len(lost)} | {names or '-'} |")
    n = fixed_all + lost_all
    p = binomtest(fixed_all, n, 0.5).pvalue if n else 1.0
    print(f"all: fixed {fixed_all}, lost {lost_all}; exact McNemar p = {p:.2g}")
    same = sum(base_rows[k] == new_rows[k] for k in keys)
    print(f"rows identical in every field: {same}/{len(keys)}")


if __name__ == "__main__":
    main()
