"""Figures of the experiments (matplotlib, Agg backend, imported only here)."""

from __future__ import annotations

import numpy as np

from tiltcal.base.atomic import write_with

__all__ = ["pyplot", "save_figure", "view_styles", "plot_noise_sweep", "plot_cod_study"]

_PANELS = (
    ("R: sensor tilt", ("rho", "sigma")),
    ("S: rotation", ("theta", "phi", "psi")),
    ("T: translation", ("tx", "ty", "tz")),
    ("lambda: focal length", ("lambda",)),
)


def pyplot():
    """matplotlib's pyplot on the Agg backend (no screen needed), imported on first use."""
    import matplotlib  # deferred: start-up time

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: start-up time

    return plt


def save_figure(fig, path, dpi: int = 110) -> None:
    """Save ``fig`` atomically (never a half-written figure); the format follows ``path``'s extension."""
    write_with(path, lambda tmp: fig.savefig(tmp, dpi=dpi))


# distinct (not paired, not pastel) colours; the markers change once every colour is used
_QUALITATIVE = "tab10"
_MARKERS = ("o", "s", "^", "D", "v", "P", "<", ">", "h", "*")


def view_styles(n: int) -> list[tuple[tuple[float, float, float, float], str]]:
    """``(colour RGBA, marker)`` of ``n`` series, every pair distinct for up to 100 series.

    The colours are the qualitative map ``tab10`` (ten distinct hues), in order; the marker is the
    same for the first ten series and changes with every further ten, so series 0 and 10 share a
    colour but not a marker.
    """
    cmap = pyplot().get_cmap(_QUALITATIVE)
    return [(tuple(float(c) for c in cmap(i % cmap.N)), _MARKERS[(i // cmap.N) % len(_MARKERS)]) for i in range(n)]


# parameters whose truth is (near) zero: a relative error means nothing, they are drawn in degrees
_ABSOLUTE = {"rho": "0", "theta": "0.10", "psi": "0.02"}


def _series(ax, levels, get, name, key_mean, key_std, colour, style, shift, label_unit=""):
    for stage, off, mk in (("analytic", -1, "s"), ("refined", 1, "o")):
        x = np.array(levels) + off * 0.004 + shift
        m = [get[(name, stage, lv)][key_mean] for lv in levels]
        sd = [get[(name, stage, lv)][key_std] for lv in levels]
        ax.errorbar(
            x,
            m,
            yerr=sd,
            fmt=mk + (style if stage == "refined" else "--"),
            color=colour,
            ms=4,
            capsize=2,
            mfc="none" if stage == "analytic" else colour,
            label=f"{name} {stage}{label_unit}",
        )


def plot_noise_sweep(rows: list[dict], path) -> None:
    """The paper's Fig. 5 layout: four panels (R, S, T, lambda), mean relative error with
    one-standard-deviation error bars for the analytic and the refined estimates, and the
    Cramér-Rao bound as a +-1 sigma band around 0. Parameters whose truth is 0 or nearly so
    (``rho = 0``, ``theta = 0.10``, ``psi = 0.02`` deg) have no meaningful relative error: they are
    drawn as absolute errors in degrees on the right axis, dotted."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5), sharex=True)
    levels = sorted({r["level_px"] for r in rows})
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    get = {(r["parameter"], r["stage"], r["level_px"]): r for r in rows}
    for ax, (title, names) in zip(axes.ravel(), _PANELS):
        ax.axhline(0.0, color="0.6", lw=0.8)
        rel = [n for n in names if n not in _ABSOLUTE]
        absolute = [n for n in names if n in _ABSOLUTE]
        for i, name in enumerate(rel):
            col = colours[i % len(colours)]
            _series(ax, levels, get, name, "mean_rel_error_pct", "std_rel_error_pct", col, "-", (i - 1) * 0.002)
            truth = abs(get[(name, "refined", levels[0])]["truth"])
            crlb = np.array([get[(name, "refined", lv)]["crlb_sigma"] for lv in levels]) / truth * 100.0
            ax.fill_between(levels, -crlb, crlb, color=col, alpha=0.12, label=f"{name} Cramér-Rao +-1 sigma")
        if absolute:
            ax2 = ax.twinx()
            for j, name in enumerate(absolute):
                col = ("0.3", "tab:purple", "tab:brown")[j]
                _series(
                    ax2,
                    levels,
                    get,
                    name,
                    "mean_error",
                    "std_error",
                    col,
                    ":",
                    0.002 * j,
                    f" (truth {_ABSOLUTE[name]} deg)",
                )
                crlb = np.array([get[(name, "refined", lv)]["crlb_sigma"] for lv in levels])
                ax2.fill_between(levels, -crlb, crlb, color=col, alpha=0.08)
            ax2.set_ylabel("absolute error (deg), dotted")
            ax2.legend(loc="lower left", fontsize=7)
        ax.set_title(title)
        ax.set_ylabel("relative error (%)")
        ax.legend(fontsize=7, ncol=2, loc="upper left")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("pixel noise, standard deviation (px)")
    fig.suptitle("Error against pixel noise: the paper's camera (mean, error bars = 1 std. dev., bands = Cramér-Rao)")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def plot_cod_study(study: dict, path) -> None:
    """Heat maps of both centre criteria around the truth with each search's path."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.2))
    u, v = study["u"], study["v"]
    for ax, (name, label) in zip(
        axes,
        (
            ("paper", "paper's E = |u0 - u0*| + |v0 - v0*| (px)"),
            ("residual", "log10 gRAC residual (smallest eigenvalue)"),
        ),
    ):
        z = study[name] if name == "paper" else np.log10(np.maximum(study[name], 1e-300))
        im = ax.pcolormesh(u, v, z, shading="nearest", cmap="viridis")
        fig.colorbar(im, ax=ax, label=label)
        path_px = np.asarray(study["paths"][name])
        inside = (path_px[:, 0] >= u[0]) & (path_px[:, 0] <= u[-1]) & (path_px[:, 1] >= v[0]) & (path_px[:, 1] <= v[-1])
        ax.plot(
            path_px[inside, 0],
            path_px[inside, 1],
            "w.-",
            ms=5,
            lw=1,
            label="search path (start, then best of each round)",
        )
        ax.plot(*path_px[0], "wo", ms=7, mfc="none", mew=1.5, label="search start")
        ax.plot(*study["truth"], "r+", ms=14, mew=2, label="true centre")
        ax.plot(*path_px[-1], "wx", ms=10, mew=2, label="search result")
        ax.set_xlabel("u0 (px)")
        ax.set_ylabel("v0 (px)")
        ax.set_title(f"{name} criterion")
        ax.invert_yaxis()
        ax.set_aspect("equal")
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle("Centre-of-distortion scores around the truth (the paper's camera, one 2.5-D view)")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
