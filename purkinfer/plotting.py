"""Figures: 12-lead ECGs in the clinical layout, bull's-eye charts.

Drawn through matplotlib's object API (:class:`matplotlib.figure.Figure`), so importing or
calling these never changes matplotlib's global backend.

``plot_ecgs([sim, clinical], ["simulated", "clinical"], "ecg.png")`` draws each lead in its own
panel, laid out as clinicians read a 12-lead ECG (3 rows × 4 columns: I aVR V1 V4 / II aVL V2 V5 /
III aVF V3 V6). Leads an ECG lacks are left out of that panel; a panel no ECG has says so.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .errors import ECGError, where
from .signals import ECG

#: Clinical 12-lead layout, rows of columns.
CLINICAL_LAYOUT: tuple[tuple[str, ...], ...] = (
    ("I", "aVR", "V1", "V4"),
    ("II", "aVL", "V2", "V5"),
    ("III", "aVF", "V3", "V6"),
)


def _plain_text(text) -> str:
    """``text`` with every ``$`` escaped, so matplotlib draws it as written instead of as mathtext."""
    return str(text).replace("$", r"\$")


def plot_ecgs(
    ecgs: ECG | Sequence[ECG],
    labels: Sequence[str] | None = None,
    path: str | Path = "ecg.png",
    *,
    item: int = 0,
    title: str | None = None,
    sharey: bool = True,
    ylabel: str = "normalised amplitude",
) -> Path:
    """Draw one or more ECGs (batch item ``item`` of each) overlaid in the clinical layout.

    Args:
        ecgs: an :class:`ECG` or a list of them (any leads; time axis in ms from each start).
        labels: one legend label per ECG (default "ECG 1", ...).
        path: output image (PNG/PDF/SVG by extension); parent folders are created.
        item: the batch item of every ECG that is drawn.
        title: figure title, top left (None: no title).
        sharey: one amplitude scale for all panels (default), as on clinical paper.
        ylabel: amplitude axis label (``"mV"`` for raw signals).

    Returns:
        the path written.
    """
    from matplotlib.figure import Figure

    ecgs = [ecgs] if isinstance(ecgs, ECG) else list(ecgs)
    if not ecgs:
        raise ECGError(f"{where(None, 'ecgs')}: expected at least one ECG")
    labels = list(labels) if labels is not None else [f"ECG {i + 1}" for i in range(len(ecgs))]
    # labels and titles carry subject names: text, never matplotlib mathtext (a lone "$" would not parse)
    labels = [_plain_text(label) for label in labels]
    title = _plain_text(title) if title else title
    if len(labels) != len(ecgs):
        raise ECGError(f"{where(None, 'labels')}: {len(labels)} labels for {len(ecgs)} ECGs")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(14, 8))
    axes = fig.subplots(3, 4, sharex=True, sharey=sharey)
    colours = ["k", "tab:green", "tab:red", "tab:blue", "tab:orange", "tab:purple"]
    for r, row in enumerate(CLINICAL_LAYOUT):
        for c, lead in enumerate(row):
            ax = axes[r, c]
            drawn = False
            for k, (ecg, label) in enumerate(zip(ecgs, labels)):
                if lead not in ecg.leads:
                    continue
                data = ecg.data[item, ecg.leads.index(lead)]
                data = data.detach().cpu().numpy() if hasattr(data, "detach") else np.asarray(data)
                ax.plot(ecg.time_ms, data, color=colours[k % len(colours)], lw=1.6 if k == 0 else 1.2, label=label)
                drawn = True
            ax.set_title(lead, loc="left", fontsize=11, fontweight="bold")
            ax.axhline(0.0, color="0.8", lw=0.6, zorder=0)
            ax.grid(True, color="0.92", lw=0.5)
            if not drawn:
                ax.text(0.5, 0.5, "not available", ha="center", va="center", transform=ax.transAxes, color="0.5")
            if r == 2:
                ax.set_xlabel("time (ms)")
            if c == 0:
                ax.set_ylabel(ylabel)
    handles, names = [], []
    for ax in axes.ravel():
        for h, n in zip(*ax.get_legend_handles_labels()):
            if n not in names:
                handles.append(h)
                names.append(n)
    top = 1.0
    if title:
        fig.suptitle(title, x=0.01, y=0.995, ha="left")
        top -= 0.04
    if handles:  # on its own line below the title: a long legend would run into it
        fig.legend(handles, names, loc="upper center", bbox_to_anchor=(0.5, top), ncol=len(names), frameon=False)
        top -= 0.04
    fig.tight_layout(rect=(0, 0, 1, top))
    fig.savefig(path, dpi=120)
    return path


def plot_bullseyes(
    densities: dict,
    path: str | Path,
    *,
    label: str = "posterior probability of a root in segment",
    title: str = "fraction of particles with a root",
) -> Path:
    """Bull's-eye charts of per-segment values in [0, 1], one per ventricle.

    ``densities``: name (e.g. ``"lv"``, ``"rv"``) -> (17,) values indexed by AHA segment - 1.
    Segments 1-6 basal, 7-12 mid, 13-16 apical, 17 apex; anterior at the top, septum on the
    left (the AHA convention), labelled on each chart.
    """
    import math

    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.patches import Wedge

    fig = Figure(figsize=(5 * len(densities), 5))
    axes = np.atleast_1d(fig.subplots(1, len(densities)))
    cmap = colormaps["viridis"]
    rings = [(3.0, 4.0, range(1, 7)), (2.0, 3.0, range(7, 13))]
    for ax, (name, d) in zip(axes, densities.items()):
        d = np.asarray(d, dtype=float)

        def wedge(r1, width, lo, hi, s, rr, a, ax=ax, d=d):
            ax.add_patch(Wedge((0, 0), r1, lo, hi, width=width, facecolor=cmap(d[s - 1]), edgecolor="w"))
            ax.text(
                rr * math.cos(math.radians(a)),
                rr * math.sin(math.radians(a)),
                f"{s}\n{d[s - 1]:.2f}",
                ha="center",
                va="center",
                fontsize=7,
                color="w",
            )

        for r0, r1, segs in rings:
            for i, s in enumerate(segs):
                centre = 90 + 60 * i
                wedge(r1, r1 - r0, centre - 30, centre + 30, s, 0.5 * (r0 + r1), centre)
        for s, centre in ((13, 90), (14, 180), (15, 270), (16, 0)):
            wedge(2.0, 1.0, centre - 45, centre + 45, s, 1.5, centre)
        wedge(1.0, 1.0, 0, 360, 17, 0.0, 0)
        for text, xy, rot in (
            ("anterior", (0, 4.35), 0),
            ("inferior", (0, -4.35), 0),
            ("septal", (-4.35, 0), 90),
            ("lateral", (4.35, 0), 270),
        ):
            ax.text(*xy, text, ha="center", va="center", rotation=rot, fontsize=8, color="0.3")
        ax.set_xlim(-4.7, 4.7)
        ax.set_ylim(-4.7, 4.7)
        ax.set_aspect("equal")
        ax.axis("off")
        ax.set_title(f"{name.upper()}: {title}")
    fig.colorbar(ScalarMappable(cmap=cmap, norm=Normalize(0, 1)), ax=list(axes), shrink=0.7, label=label)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def wrap_title(text: str, width_in: float, fontsize: float = 10.0) -> str:
    """``text`` broken into lines that fit ``width_in`` inches at ``fontsize`` points.

    A line holds ``0.9 · width_in · 72 / (0.6 · fontsize)`` characters: 72 points per inch, and
    0.6 em is wider than the mean character of matplotlib's default sans-serif font (DejaVu Sans,
    ~0.55 em), so a wrapped line stays inside the figure with a margin on both sides."""
    import textwrap

    chars = max(10, int(0.9 * width_in * 72.0 / (0.6 * fontsize)))
    return "\n".join(textwrap.wrap(text, chars, break_on_hyphens=False)) or text
