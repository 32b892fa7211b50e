"""The cohort's figure: population-mean PCC per subject and configuration."""

from __future__ import annotations

from ...plotting import wrap_title
from .table import pcc_summary

__all__ = ["plot_cohort"]


def plot_cohort(table, path) -> None:
    """Grouped bars: population-mean PCC per subject (groups) × configuration (bars), error bars
    the std over seeds; dots are the seeds. PNG at ``path``."""
    import numpy as np
    from matplotlib.figure import Figure

    configs, subjects, mean, std, _ = pcc_summary(table)
    fig = Figure(figsize=(max(4.0, 1.2 + 1.1 * len(subjects) * max(1, len(configs)) / 2), 3.6))
    ax = fig.add_subplot()
    width = 0.8 / max(1, len(configs))
    x = np.arange(len(subjects))
    ok = table[table["status"] == "done"]
    for i, c in enumerate(configs):
        pos = x - 0.4 + width * (i + 0.5)
        ax.bar(pos, np.nan_to_num(mean[i]), width * 0.9, yerr=np.nan_to_num(std[i]), capsize=3, label=c)
        for j, s in enumerate(subjects):
            v = ok.loc[(ok["configuration"] == c) & (ok["subject"] == s), "population_pcc_mean"].astype(float)
            ax.plot(np.full(len(v), pos[j]), v, "k.", ms=3)
    ax.set_xticks(x, subjects)
    ax.set_ylabel("PCC (population mean)")
    ax.set_ylim(min(0.0, float(np.nanmin(mean)) if np.isfinite(mean).any() else 0.0), 1.0)
    ax.legend(title="configuration", fontsize="small")
    ax.set_title(wrap_title("PCC per subject and configuration (error bars: std over seeds)", fig.get_figwidth(), 9), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=120)
