"""How often the identification report's 95 % intervals hold the true value, on seeded draws of pneuservo's own plant.

Used by ``tests/identify/test_recovery.py``; also a script for the longer measurement of
docs/identify.md ("Measured")::

    python tests/identify/interval_coverage.py 21/0 22/1 23/2 24/0          # short programmes
    python tests/identify/interval_coverage.py --full 51/0 51/1 52/0 52/1 53/0 53/1

Each draw (seed/index, ``identify.rigs.drawn_rig``) is fitted from the paper's rig with its
geometry (``identify`` defaults); each fitted field's interval either holds the true value or not.
"""

import math
import sys
import time
from pathlib import Path

import numpy as np

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from identify.rigs import drawn_rig, programme_logs  # noqa: E402
from pneuservo.identify import identify  # noqa: E402
from pneuservo.identify.report import fit_report  # noqa: E402
from pneuservo.params import describe  # noqa: E402


def fit_draw(seed: int, index: int, short: bool = True):
    """``(truth, identification, report, wall seconds)`` of one seeded draw."""
    truth, start, noise_seed = drawn_rig(seed, index)
    logs = programme_logs(truth, start, noise_seed, short=short)
    t0 = time.perf_counter()
    ident = identify(logs, start)
    wall = time.perf_counter() - t0
    return truth, ident, fit_report(ident), wall


def interval_rows(truth, report) -> list[dict]:
    """Per fitted field with an interval: ``field``, ``true``, ``value``, ``low``, ``high``, ``inside``,
    ``relative_half_width`` (the report's) and ``error_over_half_width`` (|value − true| over the half
    of the interval on the side of the truth: above 1 the truth is outside)."""
    true = {row[0]: row[1] for row in describe(truth)}
    out = []
    for row in report["fields"]:
        if not math.isfinite(row["low"]):
            continue
        t, v = true[row["field"]], row["value"]
        half = (row["high"] - v) if t >= v else (v - row["low"])
        out.append({"field": row["field"], "true": t, "value": v, "low": row["low"], "high": row["high"],
                    "inside": bool(row["low"] <= t <= row["high"]), "relative_half_width": row["relative_half_width"],
                    "error_over_half_width": abs(v - t) / half if half > 0 else math.inf})
    return out


def summary(rows: list[dict]) -> dict:
    """Counts and medians over interval rows (:func:`interval_rows` of several draws)."""
    return {"inside": sum(r["inside"] for r in rows), "intervals": len(rows),
            "median_relative_half_width": float(np.median([r["relative_half_width"] for r in rows])),
            "median_error_over_half_width": float(np.median([r["error_over_half_width"] for r in rows]))}


def main(argv: list[str]) -> None:
    short = "--full" not in argv
    draws = [tuple(int(x) for x in a.split("/")) for a in argv if not a.startswith("--")]
    rows = []
    for seed, index in draws:
        truth, ident, report, wall = fit_draw(seed, index, short)
        mine = interval_rows(truth, report)
        rows += mine
        misses = ", ".join(f"{r['field']} {100 * (r['value'] / r['true'] - 1):+.3f} % (×{r['error_over_half_width']:.2f})"
                           for r in mine if not r["inside"])
        print(f"{seed}/{index}: {sum(r['inside'] for r in mine)}/{len(mine)} inside, fit {wall:.1f} s; "
              f"outside: {misses or '-'}", flush=True)
    s = summary(rows)
    print(f"{'short' if short else 'full'} programmes: {s['inside']} of {s['intervals']} intervals hold the truth "
          f"({100 * s['inside'] / max(s['intervals'], 1):.1f} %); median half-width {100 * s['median_relative_half_width']:.3f} % "
          f"of the value; median |error| / half-width {s['median_error_over_half_width']:.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
