"""Figures (matplotlib, Agg): T surfaces, error maps, error bands across repeats, observer errors, orders.

Each function takes plain arrays or frames and writes ``<stem>.png`` and ``<stem>.pdf``; nothing here
trains or reads the store.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402
from matplotlib.ticker import LogFormatterSciNotation, LogLocator, NullFormatter  # noqa: E402

FLOOR = 1e-12  # errors below this are drawn at it on log scales
# an estimate error above this has diverged (Newton on a map that is not invertible there): drawn at it, marked
# with a triangle, so that the axis is set by the curves that stay finite
CEILING = 1e3


def _log_axes(ax, xlabel: str, ylabel: str, title: str | None = None, legend_size: int | None = 8,
              legend_below: bool = False) -> None:  # fmt: skip
    """Log y axis, axis labels, a light grid on major and minor ticks, the legend (``legend_size`` None: none;
    ``legend_below``: under the axes, where it covers no curve), and the title if given."""
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, which="both", alpha=0.3)
    if legend_size is not None and legend_below:
        ax.legend(fontsize=legend_size, loc="upper center", bbox_to_anchor=(0.5, -0.17), ncol=2, frameon=False)
    elif legend_size is not None:
        ax.legend(fontsize=legend_size)
    if title:
        ax.set_title(title)


def _mark_diverged(ax, x: np.ndarray, values, colour, markersize: int) -> bool:
    """Values above CEILING (or NaN) drawn at it with a triangle; whether there were any."""
    diverged = ~(np.asarray(values, dtype=float) <= CEILING)
    if diverged.any():
        ax.plot(x[diverged], np.full(int(diverged.sum()), CEILING), linestyle="none", marker="^", color=colour,
                markersize=markersize)  # fmt: skip
    return bool(diverged.any())


def _clipped_note(floored: bool, ceiled: bool) -> str:
    """What an axis label says of the values drawn at FLOOR or CEILING instead of where they are."""
    note = f" (below {FLOOR:g}: drawn at it)" if floored else ""
    return note + (f" (diverged, above {CEILING:g}: drawn at it, ▲)" if ceiled else "")


def save(figure, stem: Path) -> list[Path]:
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = [stem.with_suffix(".png"), stem.with_suffix(".pdf")]
    figure.savefig(paths[0], dpi=140, bbox_inches="tight")
    if figure.get_layout_engine() is not None:
        # the layout the PNG's draw computed holds at any dpi: the PDF reuses it instead of solving it again
        figure.set_layout_engine("none")
    # the same bytes every run (no creation date); the heatmaps are drawn as images at 300 dpi (rasterized=True):
    # as vector quads every PDF viewer's anti-aliasing draws light seams between the cells
    figure.savefig(paths[1], dpi=300, bbox_inches="tight", metadata={"CreationDate": None})
    plt.close(figure)
    return paths


def surfaces(grid_axes: Sequence[np.ndarray], values: np.ndarray, title: str, stem: Path) -> list[Path]:
    """values (K1*K2, n) on the tensor grid grid_axes[0] x grid_axes[1] (first coordinate slowest)."""
    n = values.shape[1]
    first, second = grid_axes
    figure, axes = plt.subplots(1, n, figsize=(5.0 * n, 4.0), squeeze=False, layout="constrained")
    for j in range(n):
        ax = axes[0, j]
        grid = values[:, j].reshape(len(first), len(second)).T  # rows: x2, columns: x1
        mesh = ax.pcolormesh(first, second, grid, shading="auto", cmap="viridis", rasterized=True)
        ax.contour(first, second, grid, colors="white", linewidths=0.5, levels=10)
        figure.colorbar(mesh, ax=ax, label=f"$T_{j + 1}(x_1, x_2)$")
        ax.set_xlabel("$x_1$")
        ax.set_ylabel("$x_2$")
        ax.set_title(f"$T_{j + 1}$")
    figure.suptitle(title)
    return save(figure, stem)


def grid_image(points: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Values at the points of a 2-d tensor grid, in any order (the paper's Chebyshev test grid runs from 0 down
    to the lower corner), as (x1 ascending, x2 ascending, image[i2, i1]) for ``pcolormesh(x1, x2, image)``."""
    x1, x2 = np.unique(points[:, 0]), np.unique(points[:, 1])
    if len(x1) * len(x2) != len(points):
        raise ValueError(f"{len(points)} points are not a {len(x1)} x {len(x2)} tensor grid")
    image = np.full((len(x2), len(x1)), np.nan)
    image[np.searchsorted(x2, points[:, 1]), np.searchsorted(x1, points[:, 0])] = values
    return x1, x2, image


MAPS_PER_ROW = 4  # panels in a row of error_maps: a solver's components side by side, then the next solver


def error_maps(
    points: np.ndarray,
    errors: Mapping[str, np.ndarray],
    title: str,
    stem: Path,
    quantity: str = r"|\hat T_{j} - T_{j}|",
) -> list[Path]:
    """|T_hat - T| (or another ``quantity`` of component j, a LaTeX template) on a 2-d tensor grid (points in any
    order): a panel per solver and component, a solver's components side by side, MAPS_PER_ROW panels a row (a
    column of six solvers shrank every panel to a thumbnail on a page)."""
    names = list(errors)
    n = next(iter(errors.values())).shape[1]
    solvers_per_row = max(1, MAPS_PER_ROW // n)
    rows = -(-len(names) // solvers_per_row)
    columns = n * min(solvers_per_row, len(names))
    figure, axes = plt.subplots(
        rows, columns, figsize=(2.3 * columns + 0.9, 2.3 * rows + 0.4), squeeze=False, layout="constrained",
        sharex=True, sharey=True,
    )  # fmt: skip
    stacked = np.concatenate([np.abs(e).ravel() for e in errors.values()])
    finite = stacked[np.isfinite(stacked)]
    top = max(float(finite.max()) if len(finite) else 1.0, FLOOR * 10)
    norm = LogNorm(vmin=max(FLOOR, top * 1e-8), vmax=top)
    clipped = False
    for index, name in enumerate(names):
        for j in range(n):
            ax = axes[index // solvers_per_row, n * (index % solvers_per_row) + j]
            values = np.abs(errors[name][:, j])
            clipped |= bool(np.any(values < norm.vmin))
            x1, x2, shown = grid_image(points, np.clip(values, norm.vmin, None))
            mesh = ax.pcolormesh(x1, x2, shown, norm=norm, cmap="magma", shading="nearest", rasterized=True)
            ax.set_title(f"{name}\n${quantity.format(j=j + 1)}$", fontsize=8)
            if np.all(values[np.isfinite(values)] < norm.vmin):  # a solid panel: say what it hides
                ax.text(0.5, 0.5, f"all below the scale\n(max {np.nanmax(values):.1e})", transform=ax.transAxes,
                        ha="center", va="center", color="white", fontsize=7)  # fmt: skip
            ax.set_xlabel("$x_1$")
            ax.set_ylabel("$x_2$")
            ax.tick_params(labelsize=7)
            ax.label_outer()  # the axes are shared: labels on the bottom row and the left column only
    for place in range(len(names) * n, rows * columns):  # the last row's empty places
        axes.flat[place].set_visible(False)
        above = axes.flat[place - columns]  # then the panel above is the bottom of its column: it shows x again
        above.xaxis.set_tick_params(labelbottom=True)
        above.set_xlabel("$x_1$")
    # every panel shares one colour scale (the norm above), so one colour bar reads them all and the panels
    # compare at a glance (a bar per panel drew the same scale 12 times and cost most of the figure's time)
    # values below the scale are drawn in its lowest colour: the bar's triangle says so
    figure.colorbar(mesh, ax=axes.ravel().tolist(), label=f"${quantity.format(j='j')}$",
                    extend="min" if clipped else "neither")  # fmt: skip
    figure.suptitle(title)
    return save(figure, stem)


def basins(
    panels: Mapping[tuple[str, str], tuple[np.ndarray, np.ndarray, np.ndarray]], horizon: int, title: str, stem: Path
) -> list[Path]:
    """panels[(row, column)] = (initial states (K, 2) of a tensor grid, settle step (K,) with -1 for never,
    leaves the domain (K,)): a grid of panels (rows: problems, columns: inverses), the settle step coloured,
    never-settling states grey, states whose true trajectory leaves the domain marked with a cross."""
    rows = list(dict.fromkeys(row for row, _ in panels))
    columns = list(dict.fromkeys(column for _, column in panels))
    figure, axes = plt.subplots(
        len(rows), len(columns), figsize=(4.4 * len(columns), 3.6 * len(rows)), squeeze=False, layout="constrained"
    )
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.75")
    mesh = None
    for (row, column), (states, settle, leaves) in panels.items():
        ax = axes[rows.index(row), columns.index(column)]
        shown = np.where(settle >= 0, settle, np.nan).astype(float)
        x1, x2, image = grid_image(states, shown)
        mesh = ax.pcolormesh(
            x1, x2, np.ma.masked_invalid(image), cmap=cmap, vmin=0, vmax=horizon, shading="nearest", rasterized=True
        )
        left = states[leaves]
        ax.scatter(left[:, 0], left[:, 1], marker="x", s=14, color="white", linewidths=0.8,
                   label="true state leaves the domain")  # fmt: skip
        ax.set_title(f"{row}, {column}: {100 * float(np.mean(settle >= 0)):.0f}% settle", fontsize=9)
        ax.set_xlabel("$x_1(0)$")
        ax.set_ylabel("$x_2(0)$")
    for ax in axes.ravel():
        if not ax.has_data():
            ax.set_visible(False)
    if mesh is not None:
        figure.colorbar(mesh, ax=axes[:, -1].tolist(), label="settle step (grey: never)")
    handles, labels = next(
        (ax.get_legend_handles_labels() for ax in axes.ravel() if ax.get_legend_handles_labels()[0]), ([], [])
    )
    if handles:
        figure.legend(handles[:1], labels[:1], loc="outside lower center", fontsize=8, facecolor="0.55")
    figure.suptitle(title)
    return save(figure, stem)


def error_bands(s: np.ndarray, bands: Mapping[str, np.ndarray], title: str, stem: Path) -> list[Path]:
    """bands[name]: (3, len(s), n) = p5, median, p95 of |T_hat - T| along the diagonal x1 = x2 = s."""
    n = next(iter(bands.values())).shape[2]
    from matplotlib.legend_handler import HandlerTuple

    figure, axes = plt.subplots(1, n, figsize=(4.6 * n, 3.6), squeeze=False, layout="constrained")
    entries = {}
    for j in range(n):
        ax = axes[0, j]
        for name, band in bands.items():
            low, median, high = (np.clip(band[k, :, j], FLOOR, None) for k in range(3))
            patch = ax.fill_between(s, low, high, alpha=0.25, color=colour_of(name), linewidth=0)
            (line,) = ax.plot(s, median, color=colour_of(name))
            entries[name] = (patch, line)  # the swatch: the band with its median line over it, in the line's colour
        _log_axes(ax, "$s$ on the diagonal $x_1 = x_2 = s$", f"$|\\hat T_{j + 1} - T_{j + 1}|$", legend_size=None)
    figure.suptitle(title)
    # one legend for both panels, below them (inside an axes it covered the upper band), as wide as the panels
    figure.legend(
        list(entries.values()), list(entries), handler_map={tuple: HandlerTuple(ndivide=1)}, loc="outside lower center",
        ncol=min(3, len(entries)), fontsize=8, frameon=False, title="median (line) and 5-95% band", title_fontsize=8,
    )  # fmt: skip
    return save(figure, stem)


STYLES = (("-", "o"), ("--", "s"), (":", "^"), ("-.", "D"), ((0, (5, 1, 1, 1)), "v"), ((0, (1, 2)), "x"))
# one colour per method in every figure, by its name or title (tab20: 20 colours, then the name's hash)
PALETTE = tuple(plt.get_cmap("tab20").colors[0::2] + plt.get_cmap("tab20").colors[1::2])
KNOWN_METHODS = (
    "PINN greedy",
    "PINN entire domain",
    "PINN black-box (greedy)",
    "power series",
    "KKL regression",
    "KKL regression (Adam)",
    "PINN Adam",
    "polynomial collocation",
    "random-feature collocation",
    "the exact $T$",
    "analytic $T^{-1}$",
    "EKF",
    "UKF",
)  # the built-in solvers' titles, and the observer's other estimators


def _method_place(label: str, places: int) -> int:
    """A method's place among ``places`` styles: a built-in's by its place in KNOWN_METHODS (the longest one the
    label holds, so "Newton on PINN greedy" and "PINN greedy (median)" are PINN greedy's), any other's from a hash
    of its label up to " (" among the places after the built-ins' (where there are any), the same in every run."""
    import zlib

    text = str(label)
    known = [method for method in KNOWN_METHODS if method in text]
    if known:
        return KNOWN_METHODS.index(max(known, key=len)) % places
    hashed = zlib.crc32(text.split(" (")[0].encode())
    others = places - len(KNOWN_METHODS)
    return len(KNOWN_METHODS) + hashed % others if others > 0 else hashed % places


def colour_of(label: str) -> tuple[float, float, float]:
    """A method's colour in every figure (``_method_place`` in PALETTE)."""
    return PALETTE[_method_place(label, len(PALETTE))]


MARKERS = "osD^vP*Xh<>p"


def marker_of(label: str) -> str:
    """A method's marker in every figure that marks points (``_method_place`` in MARKERS)."""
    return MARKERS[_method_place(label, len(MARKERS))]


def observer_errors(
    curves: Mapping[str, np.ndarray],
    title: str,
    stem: Path,
    threshold: float = 1e-3,
    deviations: Mapping[str, np.ndarray] | None = None,
    reference: str = "",
    tolerance: float | None = None,
) -> list[Path]:
    """Left: curves[name] = |x_hat(t) - x(t)|_inf per step. Every curve has its own line style and marker
    (placed at staggered steps), so curves that coincide, as they do while the observer's transient A^t
    dominates, stay visible. Right, if ``deviations`` is given: |x_hat(t) - x_hat_reference(t)|_inf, what
    each map adds to the estimate beyond the ``reference`` estimate (the closed-form inverse)."""
    panels = 2 if deviations else 1
    figure, axes = plt.subplots(1, panels, figsize=(6.4 * panels, 4.2), squeeze=False)
    names = list(dict.fromkeys([*curves, *(deviations or {})]))

    def draw(ax, series: Mapping[str, np.ndarray]) -> None:
        for name, values in series.items():
            index = names.index(name)  # one style per map in both panels
            line, marker = STYLES[index % len(STYLES)]
            values = np.where(np.isnan(values), np.inf, np.asarray(values, dtype=float))
            steps = np.arange(len(values))
            _mark_diverged(ax, steps, values, colour_of(name), 5)
            ax.plot(
                steps,
                np.clip(values, FLOOR, CEILING),
                color=colour_of(name),
                linestyle=line,
                marker=marker,
                markersize=4,
                markevery=(index, len(names) + 1),
                fillstyle="none",
                label=name,
            )

    every = [np.asarray(v, dtype=float) for v in [*curves.values(), *(deviations or {}).values()] if len(v)]
    below = _clipped_note(any(np.nanmin(v) < FLOOR for v in every), any(np.any(~(v <= CEILING)) for v in every))
    ax = axes[0, 0]
    draw(ax, curves)
    ax.axhline(threshold, color="grey", linestyle="--", linewidth=0.8, label=f"settled: below {threshold:g}")
    _log_axes(ax, "step $t$", r"$\|\hat x(t) - x(t)\|_\infty$" + below, title, legend_below=True)
    if deviations:
        ax = axes[0, 1]
        draw(ax, deviations)
        if tolerance is not None:
            ax.axhline(tolerance, color="grey", linestyle=":", linewidth=0.8, label=f"Newton's tolerance {tolerance:g}")
        _log_axes(
            ax,
            "step $t$",
            r"$\|\hat x(t) - \hat x_{\mathrm{ref}}(t)\|_\infty$" + below,
            f"what each map adds, against the {reference}",
            legend_below=True,
        )
    figure.tight_layout()
    return save(figure, stem)


def noise_robustness(
    panels: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]], title: str, stem: Path
) -> list[Path]:
    """panels[start][estimator] = (noise levels, median, p5, p95) of the steady error: one panel per set of
    initial states, the noise levels evenly spaced (0 included), one style per estimator in every panel,
    5th-95th percentile bars over noise seeds."""
    names = list(dict.fromkeys(name for curves in panels.values() for name in curves))
    figure, axes = plt.subplots(1, len(panels), figsize=(6.0 * len(panels), 4.2), squeeze=False, sharey=True)
    offsets = np.linspace(-0.15, 0.15, max(len(names), 1))  # side by side, so that bars do not overlap
    floored = ceiled = False
    for ax, (start, curves) in zip(axes[0], panels.items()):
        levels = sorted({float(v) for values in curves.values() for v in values[0]})
        for name, (noise, median, p5, p95) in curves.items():
            index = names.index(name)
            line, marker = STYLES[index % len(STYLES)]
            where = np.array([levels.index(float(v)) for v in noise]) + offsets[index]
            shown = np.clip(median, FLOOR, CEILING)  # a diverged estimate at the ceiling, marked below
            floored |= bool(np.any(median < FLOOR))
            finite = np.isfinite(median)
            ceiled |= _mark_diverged(ax, where, median, colour_of(name), 6)
            ax.errorbar(
                where[finite],
                shown[finite],
                yerr=np.abs(np.clip(np.vstack([p5, p95])[:, finite], FLOOR, CEILING) - shown[finite]),
                color=colour_of(name),
                linestyle=line,
                marker=marker,
                markersize=5,
                fillstyle="none",
                capsize=2,
                label=name,
            )
        ax.set_xticks(range(len(levels)), [f"{v:g}" for v in levels])
        _log_axes(ax, r"measurement noise $\sigma$", "", start, legend_size=7, legend_below=True)
    below = _clipped_note(floored, ceiled)
    axes[0, 0].set_ylabel("steady error\n(median over initial states)" + (f"\n{below.strip()}" if below else ""))
    figure.suptitle(title)
    figure.tight_layout()
    return save(figure, stem)


def orders(table: Mapping[tuple[str, str], tuple[np.ndarray, np.ndarray]], title: str, stem: Path) -> list[Path]:
    """table[(problem, component)] = (orders, Linf error on the test grid): the problem's colour, the component's
    line style (a component "" for a problem's one curve)."""
    figure, ax = plt.subplots(figsize=(6.0, 4.0))
    components = sorted({component for _, component in table})
    for (system, component), (x, y) in table.items():
        line, marker = STYLES[components.index(component) % len(STYLES)]
        label = f"{system} {component}".strip()
        ax.plot(x, np.clip(y, FLOOR, None), marker=marker, linestyle=line, color=colour_of(system), label=label)
    _log_axes(ax, "power-series order", r"$L_\infty$ error on the test grid", title)
    return save(figure, stem)


def residual_strips(rows, stem: Path) -> list[Path]:
    """rows: a frame with columns problem, solver (its title) and residual (one map's largest residual
    component Linf): one panel per problem, each repeat a dot per solver, the median a bar."""
    problems = list(dict.fromkeys(rows["problem"]))
    figure, axes = plt.subplots(1, len(problems), figsize=(4.2 * len(problems), 3.6), squeeze=False)
    for ax, problem in zip(axes[0], problems):
        part = rows[rows["problem"] == problem]
        solvers = list(dict.fromkeys(part["solver"]))
        for position, solver in enumerate(solvers):
            values = np.clip(part.loc[part["solver"] == solver, "residual"].to_numpy(float), FLOOR, None)
            jitter = np.linspace(-0.15, 0.15, len(values)) if len(values) > 1 else np.zeros(1)
            ax.plot(position + jitter, values, "o", markersize=3, alpha=0.6, color=colour_of(solver))
            ax.hlines(np.median(values), position - 0.25, position + 0.25, color="black", linewidth=1.5)
        ax.set_xticks(range(len(solvers)), solvers, rotation=20, ha="right", fontsize=8)
        ax.set_yscale("log")
        ax.grid(True, which="both", axis="y", alpha=0.3)
        ax.set_title(problem)
        ax.set_ylabel(r"functional-equation residual, $L_\infty$")
    figure.tight_layout()
    return save(figure, stem)


def time_to_accuracy(rows, stem: Path, ylabel: str, title_of: Mapping[str, str] | None = None) -> list[Path]:
    """rows: a frame with columns problem, solver (its title), seconds (one repeat's) and error (that repeat's
    accuracy measure): one log-log panel per problem, each solver a point at its medians with bars from the 5th
    to the 95th percentile on both axes (a deterministic solver's one repeat: a point)."""
    problems = list(dict.fromkeys(rows["problem"]))
    figure, axes = plt.subplots(1, len(problems), figsize=(4.6 * len(problems), 4.0), squeeze=False)
    solvers = list(dict.fromkeys(rows["solver"]))  # one colour and marker per solver, in every figure
    for ax, problem in zip(axes[0], problems):
        part = rows[rows["problem"] == problem]
        for solver in solvers:
            group = part[part["solver"] == solver]
            seconds = group["seconds"].to_numpy(float)
            error = group["error"].to_numpy(float)
            keep = np.isfinite(seconds) & np.isfinite(error)
            if not keep.any():
                continue
            seconds, error = np.clip(seconds[keep], 1e-4, None), np.clip(error[keep], FLOOR, None)
            x, y = np.median(seconds), np.median(error)
            x_band, y_band = np.percentile(seconds, [5, 95]), np.percentile(error, [5, 95])
            ax.errorbar(
                x, y, xerr=[[x - x_band[0]], [x_band[1] - x]], yerr=[[y - y_band[0]], [y_band[1] - y]],
                fmt=marker_of(solver), color=colour_of(solver), capsize=3, markersize=6,
                label=f"{solver} ({len(error)})",
            )  # fmt: skip
        ax.set_xscale("log")
        # labels at 1, 2 and 5 of each decade only: on an axis under a decade wide matplotlib labels every minor
        # tick, and those ran into each other
        ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.xaxis.set_major_formatter(LogFormatterSciNotation(labelOnlyBase=False))
        ax.xaxis.set_minor_formatter(NullFormatter())
        title = (title_of or {}).get(problem, problem)
        _log_axes(ax, "seconds per repeat (one thread)", ylabel, title, legend_size=7)
    figure.tight_layout()
    return save(figure, stem)
