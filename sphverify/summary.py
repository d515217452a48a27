"""What a run prints: per scene, the verdicts of its headline rows (L-infinity, band and
interior) counted, the rows that disagree with their prediction in the expectations, and where
the full report is -- every line within :data:`WIDTH` columns. The full tables are the report's
(and the command line's ``--tables``)."""

from __future__ import annotations

import textwrap

from .gate import headline, selected_rows
from .paths import one_line

__all__ = ["WIDTH", "lines"]

WIDTH = 100
SHOWN = 6          # disagreeing rows listed per scene; the rest are counted


def _wrap(text: str, indent: str = "    ") -> list[str]:
    return textwrap.wrap(one_line(text, 10_000), WIDTH, subsequent_indent=indent,
                         break_on_hyphens=False)


def _disagreements(head, expectations) -> dict[str, list[str]]:
    """Per scene, the headline rows of ``head`` that fall short of an expectation, described."""
    out: dict[str, list[str]] = {}
    for e, rows in selected_rows(head, expectations):
        for r in rows:
            why = e.shortfall(r)
            if why:
                out.setdefault(r.scene, []).append(
                    f"{r.kernel} {r.level} {r.operator}/{r.variant} {r.treatment} "
                    f"{r.region}: {why}")
    return out


def lines(study, out, expectations=None) -> list[str]:
    """The summary of ``study`` (written to the folder ``out``), checked against
    ``expectations`` (a list of gate.Expectation) where given."""
    head = headline(study.orders)
    differs = _disagreements(head, expectations or [])
    text = []
    for scene in study.scene_names:
        rows = head[head.scene == scene]
        counts = rows.verdict.value_counts()
        tally = ", ".join(f"{n} {v}" for v, n in sorted(counts.items(), key=lambda c: -c[1]))
        text += _wrap(f"{scene}: {len(rows)} headline rows: {tally or 'none'}")
        off = differs.get(scene, [])
        for d in off[:SHOWN]:
            text += _wrap(f"  differs from its prediction: {d}", "      ")
        if len(off) > SHOWN:
            text.append(f"  ... and {len(off) - SHOWN} more rows that differ (report.md)")
    failed = int((study.results.status != "ok").sum())
    cached = f" ({study.reused} from the cache)" if study.reused else ""
    text += _wrap(f"{study.n_tasks} tasks{cached}, {len(study.results)} rows, {failed} not ok; "
                  f"report: {out}/report.md")
    return text
