#!/usr/bin/env python3
"""The issue-12 table: ``tracking`` against the field and against its own matched model.

    python -m tools.field_table out/field.csv out/matched.csv [--markdown out/field.md]

Reads campaign CSVs (``python -m tools.campaign``; any number, any split) and builds one row per
(mission, plant, control mode, disturbance): the median RMSE norm over the completed seeds of
each controller family, in mm, beside

- ``matched``: ``tracking`` given the plant's own parameters (``--model-from-plant``, label
  ``tracking@...+matched``), and the ratio ``tracking / matched``;
- the field: ``geometric``, ``nmpc``, ``px4pos`` (``px4pos`` has no control mode of its own:
  the vehicle's position controller flies, so its figure stands in both modes' rows);
- the best of the field on that row (among ``tracking`` and the field);
- any other family flown (a variant of ``tracking`` under another name), after ``matched``.

``--tracking FAMILY`` counts the targets for a variant: its figures take the ``tracking``
column, the shipped ``tracking`` becomes ``tracking (shipped)``; ``matched`` stays the shipped
configuration given the plant's model.

Below the table the issue's targets are counted (``targets``): every run completed, ``tracking``
<= 2x matched, lower than ``geometric`` and than ``px4pos``, and the issue-5 plant <= 3x the
nominal one. Pure functions (``field_rows``, ``targets``, ``render``, ``render_markdown``) so that
tests can build the table from rows they wrote.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from rich import box
from rich.table import Table

FIELD = ("nmpc", "geometric", "px4pos")
MODES = ("motors", "rates")


@dataclass
class FieldRow:
    """One (mission, plant, control, disturbance): median RMSE norm (m) per family."""

    mission: str
    plant: str
    control: str
    disturbance: str
    rmse_m: dict[str, float] = field(default_factory=dict)
    runs: dict[str, int] = field(default_factory=dict)
    completed: dict[str, int] = field(default_factory=dict)
    spread: dict[str, float] = field(default_factory=dict)  # (max - min) / median over seeds

    def ratio(self) -> float:
        """``tracking / matched`` (nan when either is missing)."""
        t, m = self.rmse_m.get("tracking", math.nan), self.rmse_m.get("matched", math.nan)
        return t / m if m > 0 else math.nan

    def best(self) -> str:
        """The family with the lowest RMSE among ``tracking`` and the field ("" if none)."""
        have = {
            k: v for k, v in self.rmse_m.items() if k in ("tracking", *FIELD) and math.isfinite(v)
        }
        return min(have, key=have.__getitem__) if have else ""

    def beats(self, other: str) -> bool | None:
        """``tracking`` lower than ``other``; None when either was not flown. A controller
        that completed none of its runs (``px4pos`` on the loop) is beaten by any figure."""
        t, o = self.rmse_m.get("tracking"), self.rmse_m.get(other)
        if t is None or o is None or not math.isfinite(t):
            return None
        if not math.isfinite(o):  # lower than a controller that completed no run
            return True if self.completed.get(other, 0) == 0 else None
        return t < o


def family(label: str) -> str:
    """``tracking@rates+matched`` -> ``matched``; ``geometric@motors`` -> ``geometric``."""
    name = label.split("@", 1)[0].split("+", 1)[0]
    return "matched" if label.endswith("+matched") and name == "tracking" else name


def field_rows(rows: Sequence[dict], tracking: str = "tracking") -> list[FieldRow]:
    """Campaign rows (``tools.campaign.read_csv``) -> one ``FieldRow`` per (mission, plant,
    control, disturbance), in order of first appearance. A family's figure is the median over
    its completed runs (nan if none completed); a row whose control is not ``motors`` or
    ``rates`` (``px4pos``: ``position``) is entered in the rows of both modes."""
    cells: dict[tuple[str, str, str, str], dict[str, list[dict]]] = {}
    order: list[tuple[str, str, str, str]] = []

    def enter(key: tuple[str, str, str, str], r: dict) -> None:
        if key not in cells:
            cells[key] = {}
            order.append(key)
        fam = family(str(r["controller"]))
        if tracking != "tracking" and fam in ("tracking", tracking):
            fam = "tracking (shipped)" if fam == "tracking" else "tracking"
        cells[key].setdefault(fam, []).append(r)

    def where(r: dict, mode: str) -> tuple[str, str, str, str]:
        return (str(r["mission"]), str(r.get("plant") or "nominal"), mode, str(r["disturbance"]))

    modeless = []
    for r in rows:
        if r["control"] in MODES:
            enter(where(r, r["control"]), r)
        else:
            modeless.append(r)
    for r in modeless:  # into the rows of the modes flown; a row of its own if none was
        keys = [where(r, m) for m in MODES if where(r, m) in cells] or [where(r, str(r["control"]))]
        for key in keys:
            enter(key, r)
    out = []
    for key in order:
        fr = FieldRow(*key)
        for fam, rs in cells[key].items():
            done = [float(r["rmse_m.norm"]) for r in rs if r["completed"] is True]
            fr.runs[fam], fr.completed[fam] = len(rs), len(done)
            med = statistics.median(done) if done else math.nan
            fr.rmse_m[fam] = med
            fr.spread[fam] = (max(done) - min(done)) / med if done and med > 0 else 0.0
        out.append(fr)
    return out


def targets(frs: Sequence[FieldRow], rows: Sequence[dict] = ()) -> dict[str, tuple[int, int]]:
    """The issue's targets as (met, of) counts over the rows that have what each needs;
    ``rows`` (the campaign's) for the completion count, each run counted once."""

    def count(pred, need) -> tuple[int, int]:
        rows = [f for f in frs if all(k in f.rmse_m for k in need)]
        return sum(bool(pred(f)) for f in rows), len(rows)

    out = {
        "every run completed": (sum(r["completed"] is True for r in rows), len(rows)),
        "every tracking run completed": (
            sum(f.completed.get("tracking", 0) for f in frs),
            sum(f.runs.get("tracking", 0) for f in frs),
        ),
        "tracking <= 2x matched": count(lambda f: f.ratio() <= 2.0, ("tracking", "matched")),
        "tracking < geometric": count(lambda f: f.beats("geometric"), ("tracking", "geometric")),
        "tracking < px4pos": count(lambda f: f.beats("px4pos"), ("tracking", "px4pos")),
        "tracking < nmpc": count(lambda f: f.beats("nmpc"), ("tracking", "nmpc")),
    }
    nominal = {(f.mission, f.control, f.disturbance): f for f in frs if f.plant == "nominal"}
    i5 = [
        (f, nominal[(f.mission, f.control, f.disturbance)])
        for f in frs
        if f.plant == "issue5" and (f.mission, f.control, f.disturbance) in nominal
    ]
    i5 = [(f, n) for f, n in i5 if "tracking" in f.rmse_m and "tracking" in n.rmse_m]
    out["issue5 <= 3x nominal"] = (
        sum(f.rmse_m["tracking"] <= 3.0 * n.rmse_m["tracking"] for f, n in i5),
        len(i5),
    )
    return out


def columns(frs: Sequence[FieldRow]) -> list[str]:
    """The families present, tracking first, then the field, then matched."""
    have = {k for f in frs for k in f.rmse_m}
    known = ("tracking", *FIELD, "matched")
    return [k for k in known if k in have] + sorted(have - set(known))


def _mm(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v * 1e3:.3g}"


def _x(v: float) -> str:
    return "-" if not math.isfinite(v) else f"{v:.1f}x"


def cells(frs: Sequence[FieldRow]) -> tuple[list[str], list[list[str]]]:
    """Headers and string cells (RMSE in mm), shared by ``render`` and ``render_markdown``."""
    cols = columns(frs)
    dist = len({f.disturbance for f in frs}) > 1
    heads = ["mission", "plant", "control", *(["disturbance"] if dist else [])]
    heads += [*cols, "tracking / matched", "best of the field"]
    body = []
    for f in frs:
        row = [f.mission, f.plant, f.control, *([f.disturbance] if dist else [])]
        row += [_mm(f.rmse_m.get(c)) for c in cols]
        row += [_x(f.ratio()), f.best()]
        body.append(row)
    return heads, body


def render(frs: Sequence[FieldRow], title: str = "") -> Table:
    """The table for a terminal (rich)."""
    heads, body = cells(frs)
    t = Table(
        title=title or "RMSE norm (mm), median over seeds", box=box.SIMPLE_HEAD, padding=(0, 1)
    )
    for h in heads:
        left = h in ("mission", "plant", "control", "disturbance")
        t.add_column(h, justify="left" if left else "right", no_wrap=True)
    for row in body:
        t.add_row(*row)
    return t


def render_markdown(frs: Sequence[FieldRow], rows: Sequence[dict] = (), caption: str = "") -> str:
    """The table and the target counts (``targets``) as Markdown."""
    heads, body = cells(frs)
    k = 4 if "disturbance" in heads else 3
    lines = [caption, ""] if caption else []
    lines.append("| " + " | ".join(heads) + " |")
    lines.append("| " + " | ".join(["---"] * k + ["---:"] * (len(heads) - k - 1) + ["---"]) + " |")
    lines += ["| " + " | ".join(r) + " |" for r in body]
    lines.append("")
    lines += [f"- {name}: {met} of {of}" for name, (met, of) in targets(frs, rows).items()]
    spread = max((s for f in frs for s in f.spread.values()), default=0.0)
    lines.append(f"- largest spread over seeds in one cell: {spread:.2g} of its median")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console

    from tools.campaign import read_csv

    ap = argparse.ArgumentParser(prog="python -m tools.field_table", description=__doc__)
    ap.add_argument("csv", nargs="+", type=Path, help="campaign CSVs (tools.campaign --csv)")
    ap.add_argument("--markdown", type=Path, help="also write the table as Markdown here")
    ap.add_argument(
        "--tracking",
        default="tracking",
        metavar="FAMILY",
        help="the controller family the targets are counted for (a variant of tracking, e.g. "
        "tracking_stage; the shipped one becomes the column 'tracking (shipped)')",
    )
    args = ap.parse_args(argv)
    rows: list[dict] = []
    for p in args.csv:
        try:
            rows += read_csv(p)
        except (OSError, KeyError, UnicodeDecodeError) as e:
            print(f"field_table: {p}: cannot read a campaign CSV: {e}", file=sys.stderr)
            return 2
    try:
        frs = field_rows(rows, args.tracking)
    except KeyError as e:
        print(f"field_table: a CSV lacks the column {e}", file=sys.stderr)
        return 2
    out = Console()
    if not out.is_terminal:  # a log or a pipe: no terminal width to fit, keep the numbers whole
        out = Console(width=160)
    out.print(render(frs))
    for name, (met, of) in targets(frs, rows).items():
        out.print(f"{name}: {met} of {of}", markup=False, highlight=False)
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(render_markdown(frs, rows), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
