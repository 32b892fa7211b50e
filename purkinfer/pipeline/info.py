"""``purkinfer info`` and ``purkinfer export``: describe a subject, write its heart as VTU."""

from __future__ import annotations

from pathlib import Path

from ..geometry import mesh_quality
from ..geometry.heart import MASK_FIELDS, VECTOR_FIELDS


def subject_info(subject) -> dict:
    """JSON-ready description of a :class:`~purkinfer.subjects.Subject`: sizes, endocardial
    sets, volume (ml), electrodes, ECG, the loader's mesh report and the mesh checks
    (``mesh_checks``: what the loader's checks found and repaired, or a check of the heart now
    when no loader ran them, e.g. the synthetic heart; None for a node cloud)."""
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
        "mesh_checks": mesh_checks(heart),
        **{
            k: subject.info[k]
            for k in ("elements", "joined", "fibres", "fibre_agreement_with_rule_based_deg", "landmarks", "regions")
            if k in subject.info
        },
    }


def mesh_checks(heart) -> dict | None:
    """JSON-ready mesh-check report of a heart (:meth:`MeshReport.as_dict`): the one its loader
    made, else a fresh inspection (nothing repaired); None for a node cloud."""
    if heart.mesh_report is not None:
        return heart.mesh_report.as_dict()
    if heart.tetrahedra is None:
        return None
    from ..geometry.mesh_checks import check_mesh

    fields = {k: getattr(heart, k) for k in (*VECTOR_FIELDS, *MASK_FIELDS)}
    return check_mesh(
        heart.nodes, heart.tetrahedra, fields, electrodes=heart.electrodes, source=heart.source, repair=False
    ).report.as_dict()


def export_heart(subject, out: str | Path) -> str:
    """Write the subject's heart with every node field to ``out`` (.vtu); returns a one-line
    report."""
    from ..geometry.io import HEART_POINT_FIELDS, write_heart_vtu

    heart = subject.heart
    path = write_heart_vtu(heart, out)
    return f"wrote {path}: {heart.n_nodes} nodes, {heart.n_tetrahedra} tetrahedra, point fields {' '.join(HEART_POINT_FIELDS)}"
