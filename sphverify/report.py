"""Reports: results.csv, orders.csv, report.md and log-log figures of a study.

Everything is written into a temporary folder first and moved into place at the end, so a run
that fails never leaves a half-written report that looks complete.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

__all__ = ["write_report", "headline", "markdown"]

CASE = ["scene", "kernel", "operator", "variant", "treatment", "level", "path"]


def _fmt_order(row) -> str:
    if row is None:
        return "—"
    if row.verdict in ("exact", "no-data"):
        return row.verdict
    if row.verdict == "saturated":
        return f"saturated at {row.floor:.1e}"
    pred = "" if pd.isna(row.predicted) else f" (pred {row.predicted:+.0f})"
    return f"{row.order:+.2f} {row.verdict}{pred}"


def headline(orders: pd.DataFrame) -> dict[tuple[str, str, str], pd.DataFrame]:
    """Per (scene, kernel, path): rows treatment, columns operator/variant.

    Each cell holds the boundary-band L-infinity order and verdict, with the interior order
    beside it after a bar; on a periodic domain (no band) the interior order alone.
    """
    tables = {}
    for key, g in orders[orders.norm == "linf"].groupby(["scene", "kernel", "path"], sort=True):
        cells = {}
        for (treatment, op, var), c in g.groupby(["treatment", "operator", "variant"]):
            by = {r.region: r for r in c.itertuples()}
            band, interior = by.get("band"), by.get("interior")
            text = _fmt_order(band) if band is not None else ""
            if interior is not None:
                inner = _fmt_order(interior)
                text = f"{text} \\| int {inner}" if text else f"int {inner}"
            cells.setdefault(treatment, {})[f"{op}/{var}"] = text
        tables[key] = pd.DataFrame(cells).T.sort_index()
    return tables


def _convergence(results: pd.DataFrame) -> str:
    cols = ["n_particles", "eps", "h", "err_linf_band", "err_linf_interior", "err_l2_all"]
    out = []
    for key, g in results.groupby(CASE, sort=True):
        g = g.sort_values("abscissa", ascending=False)
        out.append(f"#### {' · '.join(str(k) for k in key)}\n")
        out.append("| N | eps | h | h/eps | Linf band | p | Linf interior | p | L2 all | p | "
                   "time [s] |\n|---|---|---|---|---|---|---|---|---|---|---|")
        prev = None
        for r in g.itertuples():
            cells = [f"{r.n_particles}", f"{r.eps:.3g}", f"{r.h:.3g}", f"{r.h / r.eps:.3g}"]
            for c in cols[3:]:
                v = getattr(r, c)
                p = "-"
                if prev is not None and v > 0 and getattr(prev, c) > 0:
                    ratio = math.log(getattr(prev, c) / v) / math.log(prev.abscissa / r.abscissa)
                    p = f"{ratio:.2f}"
                cells += ["—" if np.isnan(v) else f"{v:.3e}", p]
            cells.append(f"{r.time_s:.3f}")
            out.append("| " + " | ".join(cells) + " |")
            prev = r
        out.append("")
    return "\n".join(out)


def markdown(results: pd.DataFrame, orders: pd.DataFrame, figures: list[str]) -> str:
    """The report text: headline tables first, then the convergence table of every case."""
    lines = ["# sphverify report", "",
             "Cells: boundary-band L∞ order and verdict \\| interior (`int`) order and verdict; "
             "`pred` is the expected order from `reference/expected.toml` where one is given. "
             "Orders are least-squares slopes of ln(error) against ln(h) (ln(eps) on a fixed-h "
             "path) over the finest three levels; verdict rules: `docs/verdicts.md`.", ""]
    for (scene, kernel, path), table in headline(orders).items():
        lines += [f"## {scene} — {kernel}, path {path}", "", table.to_markdown(), ""]
    worst = orders[orders.verdict.isin(["not-asymptotic", "reference-limited", "no-data"])]
    if len(worst):
        lines += ["## Cases whose order is not to be trusted", "",
                  worst[CASE + ["region", "norm", "verdict", "pairwise"]].to_markdown(index=False),
                  ""]
    lines += ["## Convergence tables", "", _convergence(results)]
    if figures:
        lines += ["## Figures", ""] + [f"![{Path(f).stem}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def _slope_triangle(ax, x0: float, y0: float, p: float, frac: float = 0.35) -> None:
    """A triangle of slope ``p`` with its right corner at (x0, y0), legs labelled 1 and p."""
    x1 = x0 * (1 - frac)
    y1 = y0 * (x1 / x0) ** p
    ax.plot([x1, x0, x0, x1], [y1, y1, y0, y1], color="0.4", lw=0.8)
    ax.text(math.sqrt(x0 * x1), y1, "1", ha="center", va="top", fontsize=7)
    ax.text(x0, math.sqrt(abs(y0 * y1)), f" {p:g}", ha="left", va="center", fontsize=7)


def _figures(results: pd.DataFrame, orders: pd.DataFrame, folder: Path) -> list[str]:
    names = []
    keys = ["scene", "kernel", "operator", "variant", "path"]
    for key, g in results.groupby(keys, sort=True):
        fig, ax = plt.subplots(figsize=(5.5, 4.0))
        for i, (t, c) in enumerate(g.groupby("treatment", sort=True)):
            c = c.sort_values("abscissa")
            color = f"C{i % 10}"
            if c.err_linf_band.notna().any():
                ax.loglog(c.abscissa, c.err_linf_band, "o-", color=color, label=f"{t} band")
            ax.loglog(c.abscissa, c.err_linf_interior, "s--", color=color, ms=3,
                      label=f"{t} interior")
        finest = g[g.abscissa == g.abscissa.min()]
        y = np.nanmin(finest[["err_linf_band", "err_linf_interior"]].to_numpy())
        if np.isfinite(y) and y > 0:
            for p in (1, 2):
                _slope_triangle(ax, g.abscissa.min() * 2.0 * p, y / 4, p)
        ax.set_xlabel("eps" if key[-1] == "fixed-h" else "h")
        ax.set_ylabel("L∞ error")
        ax.grid(True, which="both", lw=0.3)
        ax.set_title(f"{key[0]}: {key[2]}/{key[3]}, {key[1]}, {key[4]}", fontsize=9)
        ax.legend(fontsize=6, ncol=2)
        stem = "_".join(str(k) for k in key).replace("/", "-").replace("=", "")
        name = f"figures/{stem}.png"
        fig.tight_layout()
        fig.savefig(folder / name, dpi=80)
        plt.close(fig)
        names.append(name)
    return names


def write_report(study, out: str | Path, figures: bool = True) -> Path:
    """Write results.csv, orders.csv, report.md and figures/ of ``study`` into ``out``."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".sphverify-", dir=out.parent))
    try:
        (tmp / "figures").mkdir()
        study.results.to_csv(tmp / "results.csv", index=False)
        study.orders.to_csv(tmp / "orders.csv", index=False)
        names = _figures(study.results, study.orders, tmp) if figures else []
        (tmp / "report.md").write_text(markdown(study.results, study.orders, names))
        out.mkdir(exist_ok=True)
        if (out / "figures").exists():
            shutil.rmtree(out / "figures")
        for item in tmp.iterdir():
            os.replace(item, out / item.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out
