"""Reports: results.csv, orders.csv, report.md and log-log figures of a study.

Everything is written into a temporary folder beside ``out`` first (paths.temp_dir) and moved
into place at the end, so a run that fails never leaves a half-written report that looks complete.
Names reach file names only as paths.slug and headings only as paths.one_line.
"""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from . import costs, twoscale
from .paths import one_line, replace_files, slug, temp_dir

__all__ = ["write_report", "headline", "markdown", "disagreements"]

FIGURES_PER_WORKER = 8   # below this many figures per core they are drawn in this process

CASE = ["scene", "kernel", "operator", "variant", "treatment", "level", "path"]
DISAGREE = 0.5     # observed and predicted orders further apart than this disagree


def _predictions(row) -> str:
    """' (pred +1 · ext +1)': the order from expected.toml and the one from the extension."""
    tags = [f"{name} {value:+.0f}" if float(value).is_integer() else f"{name} {value:+.1f}"
            for name, value in (("pred", row.predicted),
                                ("ext", getattr(row, "predicted_ext", math.nan)))
            if not pd.isna(value)]
    return f" ({' · '.join(tags)})" if tags else ""


def _fmt_order(row, short: bool = False) -> str:
    """'+1.01 consistent (pred +1 · ext +1)', 'inconsistent at 1.4e+00 (ext +0)', 'ref-limited
    (3e-07 vs ref 5e-08)'; with ``short``, a consistent order alone. ``pred``: the order from
    expected.toml, ``ext``: the one from the treatment's own extension."""
    if row.verdict in ("exact", "no-data"):
        return row.verdict
    if row.verdict == "reference-limited":
        return f"ref-limited ({row.finest_err:.1e} vs ref {row.finest_ref:.1e})"
    if math.isnan(row.order):
        text = f"{row.verdict} at {row.floor:.1e}" if not math.isnan(row.floor) else row.verdict
        return text if short else text + _predictions(row)
    if short and row.verdict == "consistent":
        return f"{row.order:+.2f}"
    return f"{row.order:+.2f} {row.verdict}{_predictions(row)}"


def _observed(row) -> float:
    """The observed order of a row: its fitted order, 0 for an inconsistent case (an O(1)
    error, as gate.predicted counts it), else nan."""
    if np.isfinite(row.order):
        return float(row.order)
    return 0.0 if row.verdict == "inconsistent" else math.nan


def disagreements(orders: pd.DataFrame, tol: float = DISAGREE) -> pd.DataFrame:
    """The band L-infinity rows with an order predicted from the extension where the observed
    order, the expected one (expected.toml) and that prediction are not all within ``tol`` of
    each other (those of them that are there); columns CASE, verdict, observed, predicted,
    predicted_ext, ext_note."""
    cols = CASE + ["verdict", "observed", "predicted", "predicted_ext", "ext_note"]
    if "predicted_ext" not in orders:
        return pd.DataFrame(columns=cols)
    rows = orders[(orders.region == "band") & (orders.norm == "linf")
                  & orders.predicted_ext.notna()].copy()
    rows["observed"] = [_observed(r) for r in rows.itertuples()]
    values = rows[["observed", "predicted", "predicted_ext"]].astype(float)
    spread = values.max(axis=1) - values.min(axis=1)
    return rows[spread > tol][cols].reset_index(drop=True)


def _extension_section(orders: pd.DataFrame) -> list[str]:
    """The effective jump order m* of every treatment's extension and the rows where observed,
    expected and extension-predicted orders disagree (sphverify/boundary/smoothness.py)."""
    if "ext_m" not in orders:
        return []
    band = orders[(orders.region == "band") & (orders.norm == "linf") & orders.ext_m.notna()]
    if band.empty:
        return []
    keys = ["scene", "kernel", "path", "level", "treatment"]
    jumps = band.drop_duplicates(keys + ["ext_m", "ext_m_t"])[keys + ["ext_m", "ext_m_t"]]
    lines = ["## Orders predicted from the extension", "",
             "m*: the slope of ln max |u_g - u(y_g)| against ln h over the finest levels, the "
             "treatment's source values u_g beyond the walls against the field's own "
             "continuation (`ext_m_t`: the tangential components of a vector field; inf: exact "
             "to round-off); the band order predicted from it is min(m* - k, 2) with the "
             "adjustments of docs/theory.md §4.3 (`ext` in the cells above; §4.16).", "",
             _table(jumps.sort_values(keys), index=False, floatfmt=".2f"), ""]
    odd = disagreements(orders)
    lines += [f"### Rows where observed, expected and extension-predicted orders disagree "
              f"(by more than {DISAGREE:g})", ""]
    lines += ([_table(odd, index=False, floatfmt=".2f"), ""] if len(odd) else ["None.", ""])
    return lines


def headline(orders: pd.DataFrame) -> dict[tuple[str, str, str, str], pd.DataFrame]:
    """Per (scene, kernel, path, level): rows treatment, columns operator/variant.

    Each cell holds the boundary-band L-infinity order and verdict, with the interior order
    beside it (its verdict too unless consistent); on a periodic domain the interior alone.
    """
    keys = ["scene", "kernel", "path", "level"]
    linf = orders[orders.norm == "linf"].dropna(subset=keys + ["treatment", "operator", "variant"])
    rows: dict = {}        # one pass of itertuples (per group it re-slices every column)
    for r in linf.itertuples():
        case = rows.setdefault(tuple(getattr(r, k) for k in keys), {})
        case.setdefault((r.treatment, r.operator, r.variant), {})[r.region] = r
    tables = {}
    for key in sorted(rows):
        cells = {}
        for (treatment, op, var) in sorted(rows[key]):
            by = rows[key][(treatment, op, var)]
            band, interior = by.get("band"), by.get("interior")
            text = _fmt_order(band) if band is not None else ""
            if interior is not None:
                inner = _fmt_order(interior, short=bool(text))
                text = f"{text} · int {inner}" if text else inner
            cells.setdefault(treatment, {})[f"{op}/{var}"] = text
        tables[key] = pd.DataFrame(cells).T.sort_index()
    return tables


def _convergence(results: pd.DataFrame) -> str:
    """Per case: N, eps, h, h/eps, errors with pairwise orders, the reference's own error beside
    each SPH error (when the field is a FEM reference), the time of the case (set-up, assembly,
    evaluation) and of one evaluation alone (the median of repeats)."""
    cols = ["err_linf_band", "err_linf_interior", "err_l2_all"]
    out = []
    results = results.dropna(subset=CASE)
    cases = results.groupby(CASE).indices       # positions; one pass of itertuples for all
    rows = list(results.itertuples())           # (per group it re-slices every column)
    abscissa, ref = results.abscissa.to_numpy(), results.ref_err.to_numpy()
    for key in sorted(cases):
        at = cases[key][np.argsort(-abscissa[cases[key]], kind="stable")]
        fem = bool((ref[at] > 0).any())
        head = ["N", "eps", "h", "h/eps", "L∞ band", "p"] + (["ref band"] if fem else []) + [
            "L∞ interior", "p"] + (["ref int"] if fem else []) + ["L2 all", "p", "time [s]",
                                                                   "eval [s]"]
        out.append(f"#### {one_line(' · '.join(str(k) for k in key))}\n")
        out.append("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
        prev = None
        for r in (rows[i] for i in at):
            cells = [f"{r.n_particles}", f"{r.eps:.3g}", f"{r.h:.3g}", f"{r.h / r.eps:.3g}"]
            for c in cols:
                v = getattr(r, c)
                p = "-"
                if prev is not None and v > 0 and getattr(prev, c) > 0:
                    ratio = math.log(getattr(prev, c) / v) / math.log(prev.abscissa / r.abscissa)
                    p = f"{ratio:.2f}"
                cells += ["—" if np.isnan(v) else f"{v:.3e}", p]
                region = c.rsplit("_", 1)[1]
                if fem and region != "all":
                    cells.append(f"{getattr(r, f'ref_err_{region}'):.1e}")
            cells += [f"{r.time_s:.3f}", f"{getattr(r, 'eval_s', float('nan')):.2e}"]
            out.append("| " + " | ".join(cells) + " |")
            prev = r
        out.append("")
    return "\n".join(out)


def _cell(value):
    return one_line(value).replace("|", "\\|") if isinstance(value, str) else value


def _table(df: pd.DataFrame, **kwargs) -> str:
    """``df`` as a markdown table in which every name is one cell of one line: a name can
    neither end the table nor start a heading."""
    return df.rename(index=_cell, columns=_cell).map(_cell).to_markdown(**kwargs)


def _two_scale(maps: list[dict]) -> list[str]:
    """The two-scale section: per mapped case, the band error over (h, h/eps) with the
    continuous level as its limit, and the slowest path on which the discrete order follows
    the continuous one (sphverify.twoscale)."""
    if not maps:
        return []
    lines = ["## Two-scale maps", "",
             "Band L∞ error over h (rows) and h/eps (columns), the continuous level (the limit "
             "h/eps -> infinity, by quadrature) last; blank: beyond the map's budget. The "
             "discrete part D = E - E_c is fitted as A h^a (h/eps)^(-k) where it is at least "
             "half of E; on eps ~ h^p it is O(h^(a + (p-1) k)), so the discrete order matches "
             "the continuous order q from p_min = 1 + (q - a)/k (docs/theory.md §5.2).", ""]
    for m in maps:
        table = m["table"].dropna(axis=1, how="all")
        fit = (f"a = {m['a']:+.2f}, k = {m['k']:.2f} over {m['cells']} cells; continuous order "
               f"q = {m['q']:+.2f}; slowest path eps ~ h^p with p >= {m['p_min']:.2f}"
               if np.isfinite(m["p_min"]) else
               f"{m['cells']} resolved cells (D >= E_c): "
               + ("the discrete part is not resolved from the continuous error"
                  if m["cells"] < 4 else f"a = {m['a']:+.2f}, k = {m['k']:.2f}; continuous "
                                         f"order not measured (q = {m['q']:+.2f})"))
        title = one_line(f"{m['scene']} · {m['kernel']} · {m['treatment']} · "
                         f"{m['operator']}/{m['variant']}")
        lines += [f"### {title}", "", _table(table, floatfmt=".2e"), "", fit, ""]
    return lines


def _costs(results: pd.DataFrame, orders: pd.DataFrame) -> list[str]:
    """The cost-to-error section: per (scene, kernel, path, level), rows treatment, columns
    operator/variant, each cell the time to reach 1e-2 and 1e-3 relative error (sphverify.costs)."""
    table = costs.cost_to_error(results, orders)
    if table.empty:
        return []
    lo, hi = (f"{t:g}" for t in costs.TARGETS)
    lines = ["## Cost to reach an error", "",
             f"Run time (set-up, assembly, one evaluation) at which the relative L∞ error of the "
             f"band (the interior without walls) reaches {lo} · {hi}: interpolated on the "
             "measured levels, `~` extrapolated along the fitted error-time line of a "
             "consistent case, `<=` reached at the coarsest level, `never` where the error "
             "stops above it (sphverify/costs.py).", ""]
    for (scene, kernel, path, level), g in table.groupby(["scene", "kernel", "path", "level"],
                                                         sort=True):
        cells = {}
        for r in g.to_dict("records"):
            text = " · ".join(costs.describe(r[f"t_{t}"], r[f"how_{t}"]) for t in (lo, hi))
            cells.setdefault(r["treatment"], {})[f"{r['operator']}/{r['variant']}"] = text
        lines += [f"### {one_line(f'{scene} — {kernel}, path {path}, {level}')}", "",
                  _table(pd.DataFrame(cells).T.sort_index()), ""]
    return lines


def _stability(spectra: pd.DataFrame, runs: pd.DataFrame) -> list[str]:
    """The stability section: a verdict per case, then the spectrum of every level and the
    heat runs (sphverify.stability, sphverify.heat)."""
    if spectra is None or spectra.empty:
        return []
    from .stability import verdicts

    runs = pd.DataFrame() if runs is None else runs
    summary = verdicts(spectra, runs)
    cols = ["scene", "kernel", "operator", "variant", "treatment", "verdict", "max_real",
            "dt_max_h2", "n_null", "err_T", "order_T", "unstable_runs"]
    lines = ["## Stability", "",
             "The operator on the fluid unknowns with the treatment folded in, M u + c: "
             "`unstable` when an eigenvalue of M has a positive real part (above 1e-6 of the "
             "spectral radius, and beyond the eigenvalue's own error bound eps ||M|| kappa, "
             "`right_cond` = kappa) at some level or a time-stepping run amplifies a perturbation "
             "more than tenfold; else the heat equation's error at T against the FEM reference "
             "under refinement (Crank-Nicolson): `convergent` at `order_T`, `inconsistent` "
             "(stable, but the solution does not converge), or `stable` without a heat run "
             "(`undecided` when an eigensolver did not converge at some level, or a "
             "right-half-plane eigenvalue is inside its error bound: no claim). "
             "max Re(λ), dt_max/h² (forward Euler's limit) and the null space at the finest "
             "level (docs/theory.md §10).", "",
             _table(summary[[c for c in cols if c in summary]], index=False, floatfmt=".3g"),
             "", "### Spectra", ""]
    spec_cols = ["scene", "kernel", "operator", "variant", "treatment", "h", "eps", "n",
                 "max_real", "spectral_radius", "dt_max_h2", "n_right", "right_cond", "n_null",
                 "min_abs", "abscissa", "departure", "method", "status"]
    lines += [_table(spectra[[c for c in spec_cols if c in spectra]], index=False,
                     floatfmt=".3g"), ""]
    if not runs.empty:
        run_cols = ["scene", "kernel", "treatment", "scheme", "h", "n", "dt", "steps",
                    "err_T_band", "err_T_interior", "ref_err_T_all", "growth", "unstable",
                    "status"]
        lines += ["### Heat runs", "",
                  "u_t = lap u + f to time T with the treatment's Laplacian: explicit at "
                  "half the spectral limit, backward Euler and Crank-Nicolson with dt ~ h; the "
                  "error at T against the FEM heat reference (whose error, space and time, is "
                  "`ref_err_T`); `growth`: the largest amplification of a unit perturbation "
                  "over the run (sphverify/heat.py).", "",
                  _table(runs[[c for c in run_cols if c in runs]], index=False, floatfmt=".3g"),
                  ""]
    return lines


def markdown(results: pd.DataFrame, orders: pd.DataFrame, figures: list[str],
             maps: list[dict] | None = None, spectra: pd.DataFrame | None = None,
             runs: pd.DataFrame | None = None) -> str:
    """The report text: headline tables first, then floors, untrusted cases, the cost to reach
    an error, the two-scale maps, the stability section and the convergence table of every
    case."""
    lines = ["# sphverify report", "",
             "Cells: boundary-band L∞ order and verdict · interior (`int`) L∞ order (its verdict "
             "when not consistent); "
             "`pred` is the expected order from `reference/expected.toml` where one is given, "
             "`ext` the one computed from the treatment's own extension (below). "
             "Orders are least-squares slopes of ln(error) against ln(h) (ln(eps) on a fixed-h "
             "path) over the finest three levels; verdict rules: `docs/verdicts.md`.", ""]
    for (scene, kernel, path, level), table in headline(orders).items():
        title = one_line(f"{scene} — {kernel}, path {path}, {level}")
        lines += [f"## {title}", "", _table(table), ""]
    floors = orders[orders.verdict.isin(["saturated", "inconsistent", "flat"])
                    & (orders.norm == "linf")]
    if len(floors):
        lines += ["## Floors and how they were told apart", "",
                  "A flat error is a discretisation floor (`saturated`: it falls when the "
                  "particle sum is refined at fixed h) or the operator's own (`inconsistent`); "
                  "`flat` where no companion measurement could decide (docs/verdicts.md).", "",
                  _table(floors[CASE + ["region", "verdict", "floor", "evidence"]],
                         index=False), ""]
    worst = orders[orders.verdict.isin(["not-asymptotic", "reference-limited", "no-data"])]
    if len(worst):
        lines += ["## Cases whose order is not to be trusted", "",
                  _table(worst[CASE + ["region", "norm", "verdict", "pairwise", "evidence"]],
                         index=False), ""]
    lines += _extension_section(orders)
    lines += _costs(results, orders)
    lines += _two_scale(maps or [])
    lines += _stability(spectra, runs)
    lines += ["## Convergence tables", "", _convergence(results)]
    if figures:
        lines += ["## Figures", "", "Error against h, then error against run time (time: "
                  "particles, images, neighbour search, assembly and evaluation of that case; "
                  "lower left is better).", ""] + [f"![{Path(f).stem}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def _slope_triangle(ax, x0: float, y0: float, p: float, frac: float = 0.35) -> None:
    """A triangle of slope ``p`` with its right corner at (x0, y0), legs labelled 1 and p."""
    x1 = x0 * (1 - frac)
    y1 = y0 * (x1 / x0) ** p
    ax.plot([x1, x0, x0, x1], [y1, y1, y0, y1], color="0.4", lw=0.8)
    ax.text(math.sqrt(x0 * x1), y1, "1", ha="center", va="top", fontsize=7)
    ax.text(x0, math.sqrt(abs(y0 * y1)), f" {p:g}", ha="left", va="center", fontsize=7)


def _decade(v: float, _pos) -> str:
    """A log axis label in plain text (no mathtext layout per label): 1e-3, 1e2."""
    return f"{v:.0e}".replace("e-0", "e-").replace("e+0", "e")


def _panel(ax, c: pd.DataFrame, x: str) -> None:
    """One operator/variant: a colour per treatment, band solid, interior dashed; slope
    triangles 1 and 2 at the fine end when ``x`` is the abscissa."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullLocator

    for i, (t, d) in enumerate(c.groupby("treatment", sort=True)):
        d = d.sort_values(x)
        band = d.err_linf_band.notna().any()
        if band:
            ax.loglog(d[x], d.err_linf_band, "o-", color=f"C{i}", ms=3, label=t)
        ax.loglog(d[x], d.err_linf_interior, "s--", color=f"C{i}", ms=2, lw=0.8,
                  label=None if band else t)
    y = np.nanmin(c[c.abscissa == c.abscissa.min()][
        ["err_linf_band", "err_linf_interior"]].to_numpy())
    if x == "abscissa" and np.isfinite(y) and y > 0:
        for p in (1, 2):
            _slope_triangle(ax, c.abscissa.min() * 2.0 * p, y / 4, p)
    for axis in (ax.xaxis, ax.yaxis):   # major decades only: minor log ticks cost most of a
        axis.set_minor_locator(NullLocator())   # figure's time and say little at 72 dpi
        axis.set_major_locator(LogLocator(numticks=6))
        axis.set_major_formatter(FuncFormatter(_decade))   # plain text labels
    ax.tick_params(labelsize=6)
    ax.grid(True, lw=0.3)


def _figure(g: pd.DataFrame, title: str, x: str, path: Path) -> None:
    """Draw one figure of a panel per operator/variant into ``path``. The layout is fixed
    (``subplots_adjust``): ``tight_layout`` measured every tick label of every panel and was
    most of the time of a figure. matplotlib is imported here: only a report with figures
    needs it (``import sphverify`` stays cheap)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    panels = sorted(g.groupby(["operator", "variant"]).groups)
    cols = min(4, len(panels))
    rows = math.ceil(len(panels) / cols)
    width, height = 3.2 * cols, 2.7 * rows
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax, (op, var) in zip(axes.flat, panels):
        _panel(ax, g[(g.operator == op) & (g.variant == var)], x)
        ax.set_title(f"{op}/{var}", fontsize=8, y=1.0)   # y given: no title placement pass
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=6)
    fig.suptitle(title, fontsize=9)
    fig.subplots_adjust(left=0.55 / width, right=1 - 0.15 / width, bottom=0.35 / height,
                        top=1 - 0.55 / height, wspace=0.3, hspace=0.45)
    fig.savefig(path, dpi=72)


def _figures(results: pd.DataFrame, folder: Path, x: str = "abscissa") -> list[tuple]:
    """The figures to draw, one per (scene, kernel, path, level): (rows, title, x, path) for
    :func:`_figure` -- a panel per operator/variant, a colour per treatment, band L-infinity solid,
    interior dashed. ``x = "abscissa"``: error against h (or eps), with slope triangles 1 and 2
    at the fine end; ``x = "time_s"``: error against run time (work-precision: lower left is
    better)."""
    jobs = []
    for (scene, kernel, path, level), g in results.groupby(["scene", "kernel", "path", "level"],
                                                           sort=True):
        against = ("run time [s]" if x == "time_s" else "eps" if path == "fixed-h" else "h")
        title = (one_line(f"{scene}, {kernel}, {path}, {level}", 120) +
                 f": L-inf error vs {against} (band solid, interior dashed)")
        stem = slug(f"{scene}_{kernel}_{path}_{level}") + ("_time" if x == "time_s" else "")
        jobs.append((g, title, x, folder / "figures" / f"{stem}.png"))
    return jobs


class Drawing:
    """The figures of a study's results (:func:`_figures`), being drawn into a temporary
    folder beside ``out`` from the moment this is made, so that the caller computes the
    report's tables meanwhile; :func:`write_report` waits for them and moves them into place.
    On every core, each figure in a spawned process of its own pool, when there are enough of
    them to pay for the pool (a worker's start, matplotlib's import, is about one figure's
    time); one after another in ``wait`` otherwise, or when no worker can start (e.g. a script
    that starts processes on import). The files are the same either way; a figure's own error
    is raised by ``wait``. ``close`` (or the ``with`` block) removes the folder."""

    def __init__(self, results: pd.DataFrame, out: str | Path):
        self.folder = temp_dir(out, "figures")
        levels = _levels(results)
        self.jobs = _figures(levels, self.folder) + _figures(levels, self.folder, x="time_s")
        self.names = [f"figures/{job[-1].name}" for job in self.jobs]
        (self.folder / "figures").mkdir()
        self._pool, self._futures = None, []
        workers = min(os.cpu_count() or 1, len(self.jobs) // FIGURES_PER_WORKER)
        if workers >= 2:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            try:
                self._pool = ProcessPoolExecutor(
                    workers, mp_context=multiprocessing.get_context("spawn"))
                self._futures = [self._pool.submit(_figure, *job) for job in self.jobs]
            except RuntimeError:
                self._stop()

    def _stop(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
        self._pool, self._futures = None, []

    def wait(self) -> Path:
        """Every figure drawn: the folder whose ``figures`` holds them."""
        from concurrent.futures.process import BrokenProcessPool

        try:
            for f in self._futures:
                f.result()
            drawn = self._pool is not None
        except (BrokenProcessPool, RuntimeError):
            drawn = False
        finally:
            self._stop()
        if not drawn:
            for job in self.jobs:
                _figure(*job)
        return self.folder / "figures"

    def close(self) -> None:
        self._stop()
        shutil.rmtree(self.folder, ignore_errors=True)

    def __enter__(self) -> "Drawing":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _levels(results: pd.DataFrame) -> pd.DataFrame:
    """The levels of the sequences (companion measurements are not levels)."""
    return results[results["role"] == "main"] if "role" in results else results


def write_report(study, out: str | Path, figures: "bool | Drawing" = True) -> Path:
    """Write results.csv, orders.csv, report.md, stability.csv and heat.csv (when the study has
    spectra and heat runs) and (with ``figures``) figures/*.png of ``study`` into ``out``;
    ``figures`` may be a :class:`Drawing` of the study's results already under way (its folder
    is the caller's to close). The figures replace the PNG files of ``out/figures``; without
    figures an existing ``out/figures`` is left as it is (the report does not link it)."""
    out = Path(out)
    tmp, own = temp_dir(out, "report"), None
    try:
        own = Drawing(study.results, out) if figures is True else None
        drawing = own or (figures or None)
        levels = _levels(study.results)
        study.results.to_csv(tmp / "results.csv", index=False)
        study.orders.to_csv(tmp / "orders.csv", index=False)
        written = ["results.csv", "orders.csv", "report.md"]
        spectra, runs = (getattr(study, k, None) for k in ("stability", "heat"))
        for name, table in (("stability.csv", spectra), ("heat.csv", runs)):
            if table is not None and not table.empty:
                table.to_csv(tmp / name, index=False)
                written.append(name)
        maps = twoscale.maps(study.results)
        names = drawing.names if drawing else []
        (tmp / "report.md").write_text(markdown(levels, study.orders, names, maps, spectra,
                                                runs))
        drawn = drawing.wait() if drawing else None
        out.mkdir(exist_ok=True)
        (out / "report.md").unlink(missing_ok=True)   # until the new one is in place: no old
        if drawn is not None:                          # report beside new tables
            replace_files(drawn, out / "figures", "*.png")
        for name in written:
            os.replace(tmp / name, out / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        if own is not None:
            own.close()
    return out
