"""A :class:`~.core.Twin` from a subject and an inference folder or an activation (:func:`build`)."""

from __future__ import annotations

import json
from pathlib import Path

from ...errors import ConfigError, where
from ...forward.activation import Activation
from ...signals import ECG
from .core import Twin
from .options import TwinOptions


def build(
    subject,
    posterior=None,
    *,
    particle="best",
    params=None,
    conduction=None,
    target=None,
    options: TwinOptions | None = None,
    out=None,
    cache=None,
    progress: bool | str = False,
    resume: bool = False,
) -> Twin:
    """A :class:`Twin` of ``subject`` from an inference folder ``posterior`` (particle ``"best"``
    or an index) or an activation ``params`` (an :class:`Activation` or the ``purkinfer simulate``
    JSON). ``conduction``: a ConductionConfig, shipped name or TOML (default: the inference's, from
    its ``summary.json``, else pk200). ``target``: the clinical QRS (an ECG or CSV; default: the
    inference's ``target.csv``, else the subject's ECG). ``out``: write the files there;
    ``cache``: the calibration cache folder (:func:`~.calibration.cache_folder`); ``resume``: keep
    the configurations already finished in ``out``; ``progress``: as :class:`Twin` takes it."""
    from ...subjects import Subject, load_subject
    from ..purkinje import posterior_activation
    from ..recipes import load_conduction
    from ..simulate import check_parameters

    if (posterior is None) == (params is None):
        raise ConfigError("twin: field '--posterior/--params': give exactly one activation source")
    subj = subject if isinstance(subject, Subject) else load_subject(subject)
    summary = {}
    if posterior is not None:
        folder = Path(posterior)
        activation = posterior_activation(folder, particle)
        if (folder / "summary.json").is_file():
            summary = json.loads((folder / "summary.json").read_text())
        if target is None and (folder / "target.csv").is_file():
            target = folder / "target.csv"
    else:
        activation = params if isinstance(params, Activation) else check_parameters(params)
    if conduction is None:
        conduction = summary.get("conduction", "pk200")
    try:
        conduction = load_conduction(conduction)
    except ConfigError as exc:
        raise ConfigError(
            f"twin: field '--conduction': the inference used {conduction!r}, which is not a "
            f"shipped configuration; pass its TOML ({exc})"
        ) from None
    if isinstance(target, (str, Path)):
        target = ECG.from_csv(target)
    target = target if target is not None else subj.ecg
    if target is None:
        raise ConfigError(f"{where(subj.name, 'ecg')}: the subject has no clinical ECG; pass --target-ecg")
    return Twin(
        subj.heart,
        activation,
        target,
        conduction,
        options,
        out=out,
        cache=cache,
        name=subj.name,
        progress=progress,
        resume=resume,
    )


__all__ = ["build"]
