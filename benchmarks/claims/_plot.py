"""The one plotting helper of the claims scripts: panels of mean-over-seeds curves with a shaded band.

``figure(path, panels, caption=...)`` draws one PNG. A panel is a dict: ``title``, ``xlabel``, ``ylabel``,
optional ``logx`` / ``logy`` / ``hline`` (a reference level, e.g. the optimum) / ``xticks``
(category names at x = 0, 1, ...) / ``styles`` (label -> line style) and ``series``: a dict
``label -> (x [K], ys [seeds, K])``. Each series is drawn as its mean over seeds with a band of ± one
standard deviation (``band="std"``, the default) or of the min–max over seeds (``band="minmax"``).
The caption line under the figure states the budget.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def figure(path: Path, panels: list[dict], *, caption: str, band: str = "std", cols: int | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    cols = cols or min(len(panels), 3)
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.5 * rows + 0.5), squeeze=False)
    for ax, panel in zip(axes.flat, panels, strict=False):
        for i, (label, (x, ys)) in enumerate(panel["series"].items()):
            ys = np.atleast_2d(np.asarray(ys, dtype=float))
            mean = ys.mean(0)
            lo, hi = (ys.min(0), ys.max(0)) if band == "minmax" else (mean - ys.std(0), mean + ys.std(0))
            color = f"C{i}"
            ax.plot(x, mean, marker="o", ms=3.5, lw=1.6, color=color, label=label,
                    ls=panel.get("styles", {}).get(label, "-"))
            ax.fill_between(x, lo, hi, color=color, alpha=0.18, lw=0)
        if "hline" in panel:
            value, text = panel["hline"]
            ax.axhline(value, color="k", lw=0.8, ls="--", label=text)
        ax.set_xscale("log" if panel.get("logx") else "linear")
        ax.set_yscale("log" if panel.get("logy") else "linear")
        for axis, log in ((ax.xaxis, panel.get("logx")), (ax.yaxis, panel.get("logy"))):
            if log:  # plain numbers at the decades only: minor labels overlap on short ranges
                axis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
                axis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set(title=panel["title"], xlabel=panel["xlabel"], ylabel=panel["ylabel"])
        if "xticks" in panel:  # categories at x = 0, 1, ...
            ax.set_xticks(range(len(panel["xticks"])), panel["xticks"], rotation=15, fontsize=7)
        ax.title.set_fontsize(10)
        ax.grid(alpha=0.3, which="both" if panel.get("logx") or panel.get("logy") else "major")
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.text(0.01, 0.005, caption + f"  (band: {'min–max' if band == 'minmax' else '± std'} over seeds)",
             fontsize=7, ha="left", va="bottom", wrap=True)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    path = Path(path)
    tmp = path.with_name(f"{path.stem}.tmp{os.getpid()}.png")
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)
    plt.close(fig)
