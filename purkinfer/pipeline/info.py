"""``purkinfer info`` and ``purkinfer export``: describe a subject, write its heart as VTU."""

from __future__ import annotations

from pathlib import Path

from ..geometry import mesh_quality


def subject_info(subject) -> dict:
    """JSON-ready description of a :class:`~purkinfer.subjects.Subject`: sizes, endocardial
    sets, volume (ml), electrodes, ECG and the loader's mesh report."""
    heart, ecg = subject.heart, subject.ecg
    return {
        "name": subject.name,
        "source": subject.source,
        "nodes": heart.n_nodes,
        "tetrahedra": heart.n_tetrahedra,
        "lv_endocardium_nodes": int(heart.lv_endocardium.sum()),
        "rv_endocardium_nodes": int(heart.rv_endocardium.sum()),
        "volume_ml": round(heart.volume_ml, 3) if heart.tetrahedra is not None else None,
        "electrodes": list(heart.electrodes),
        "ecg": None
        if ecg is None
        else {
            "leads": list(ecg.leads),
            "samples": ecg.samples,
            "sampling_hz": float(ecg.sampling_hz),
        },
        "mesh": subject.info.get("mesh"),  # quality report when the loader built the tetrahedra
        "quality": mesh_quality(heart),
        **{
            k: subject.info[k]
            for k in ("elements", "joined", "fibres", "fibre_agreement_with_rule_based_deg", "landmarks", "regions")
            if k in subject.info
        },
    }


def export_heart(subject, out: str | Path) -> str:
    """Write the subject's heart with every node field to ``out`` (.vtu); returns a one-line
    report."""
    from ..geometry.io import HEART_POINT_FIELDS, write_heart_vtu

    heart = subject.heart
    path = write_heart_vtu(heart, out)
    return f"wrote {path}: {heart.n_nodes} nodes, {heart.n_tetrahedra} tetrahedra, point fields {' '.join(HEART_POINT_FIELDS)}"
