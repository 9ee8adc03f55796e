"""Issue 14's must-show counts from the row lines `benchmarks/enlarge.py` prints (its stderr or the final
table), any number of logs: per row `full`/min(`to`, guided-nn) against 0.95, `full`'s blur against `to`'s,
the self-estimate's deviation against 25%, and the mean of `full`/E_ref over the random10 rows. A row
(family, config, constraints) counts once per log. The logs' runs must have had --stages to,full (the
cells after guided-nn are then `to` and `full`).
Usage: python benchmarks/enlarge_tally.py LOG [LOG ...]
"""

import re
import sys

#: Issue 14's bounds: full at most this times min(to, guided-nn); the estimate within this fraction.
FULL_RATIO, ESTIMATE_DEVIATION = 0.95, 0.25


def _cell(text):
    """'0.0208 (3.92x) / 0.028' -> (0.0208, 0.028)."""
    return float(text.split()[0]), float(text.split("/")[1])


def read_rows(path):
    """The rows of one log: dicts of family, config, kind, e_ref, gnn, to, full (ABRDF RMSE), to_blur,
    full_blur, deviation (the estimate's, a fraction, or None)."""
    rows, seen = [], set()
    for line in open(path):
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 12 or cells[0] == "family" or not re.fullmatch(r"[\d.]+", cells[3]):
            continue
        key = tuple(cells[:3])
        if key in seen:
            continue
        seen.add(key)
        (gnn, _), (to, to_blur), (full, full_blur) = (_cell(c) for c in cells[5:8])
        found = re.search(r"\(([-+]\d+)%\)", cells[8])
        rows.append(
            dict(zip(("family", "config", "kind"), key), e_ref=float(cells[3]), gnn=gnn, to=to, full=full,
                 to_blur=to_blur, full_blur=full_blur, deviation=int(found.group(1)) / 100 if found else None)
        )  # fmt: skip
    return rows


def main():
    rows = [r for path in sys.argv[1:] for r in read_rows(path) if r["kind"] in ("top", "random10")]
    for r in rows:
        ratio = r["full"] / min(r["to"], r["gnn"])
        print(
            f"{r['family']:8s} {r['config']:11s} {r['kind']:9s} full/min {ratio:.3f} "
            f"{'met' if ratio <= FULL_RATIO else '-  '}  blur {r['full_blur']:.3f} / {r['to_blur']:.3f} "
            f"{'met' if r['full_blur'] <= r['to_blur'] else '-  '}  estimate {r['deviation']:+.0%}"
        )
    n = len(rows)
    full = sum(r["full"] <= FULL_RATIO * min(r["to"], r["gnn"]) for r in rows)
    blur = sum(r["full_blur"] <= r["to_blur"] for r in rows)
    estimate = sum(r["deviation"] is not None and abs(r["deviation"]) <= ESTIMATE_DEVIATION for r in rows)
    random10 = [r["full"] / r["e_ref"] for r in rows if r["kind"] == "random10"]
    print(f"full <= {FULL_RATIO} x min(to, guided-nn): {full} of {n}; blur <= to's: {blur} of {n}; ", end="")
    print(f"estimate within {ESTIMATE_DEVIATION:.0%}: {estimate} of {n}; ", end="")
    print(f"mean full/E_ref over {len(random10)} random10 rows: {sum(random10) / max(len(random10), 1):.2f}")


if __name__ == "__main__":
    main()
