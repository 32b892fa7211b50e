"""Every shipped conduction configuration builds on every shipped subject.

Subjects: the synthetic biventricle at 3 mm and 2 mm (and at its default 1.2 mm with ``-m slow``),
DTI004, crtdemo and Cobiveco geo1 (``-m slow``: it is tetrahedralised on loading). Real-data
subjects skip when their folder is not under ``purkinfer.resources.data_root()``.

Per subject and configuration: every candidate root has a finite, non-negative time; every
eligible endocardial node has a Purkinje path; a block leaves roots to fire; the minimal network
of all candidates honours their times; and the rules adapt exactly where the geometry leaves part
of a rule empty. The expected adaptations come from the geometry itself, not from the code under
test: crtdemo's RV endocardium has no node below ab 0.2 (checked on the Heart's own mask), so no RV
bundle can reach the ``rv_septal_paraseptal`` range [0, 0.2]; every other subject reaches every
rule's range and waypoint.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from purkinfer.conduction import ConductionConfig, PurkinjeSystem
from purkinfer.conduction.tree import BRANCH
from purkinfer.config import read_toml
from purkinfer.resources import data_root, shipped
from purkinfer.subjects import load_subject

#: subject spec -> data folder under data_root() (None: built in)
SUBJECTS = {
    "synthetic:3": None,
    "synthetic:2": None,
    "dti004": "camps-dti004-biv-clinical-ecg",
    "crtdemo": "purkinje-learning-crtdemo-biv",
    "synthetic": None,
    "cobiveco-geo1": "cobiveco-biv-surfaces",
}
SLOW = {"synthetic", "cobiveco-geo1"}
#: shipped conduction configurations (the TOMLs with a [conduction] table)
CONFIGS = sorted(name for name, path in shipped("conduction").items() if "conduction" in read_toml(path, "conduction"))
#: subject -> the (rule, ventricle, field, requested) adaptations its geometry needs
EXPECTED = {"crtdemo": [("rv_septal_paraseptal", "rv", "bundle_ab", (0.0, 0.2))]}


def test_the_shipped_configurations_are_the_known_ones():
    assert set(CONFIGS) >= {"pk200", "pk400", "simultaneous", "lbbb", "rbbb", "lafb", "lpfb"}


@functools.cache
def _heart(spec):
    return load_subject(spec).heart


def _subject(spec):
    folder = SUBJECTS[spec]
    if folder is not None and not (data_root() / folder).is_dir():
        pytest.skip(f"{spec}: data folder {data_root() / folder} not found (set PURKINFER_DATA)")
    if spec == "cobiveco-geo1":
        pytest.importorskip("gmsh", reason="cobiveco-geo1 is tetrahedralised with gmsh on loading")
    return _heart(spec)


CASES = [
    pytest.param(spec, name, id=f"{spec}-{name}", marks=[pytest.mark.slow] if spec in SLOW else [])
    for spec in SUBJECTS
    for name in CONFIGS
]


@pytest.mark.parametrize("spec, name", CASES)
def test_configuration_builds_and_times_every_root(spec, name):
    heart = _subject(spec)
    config = ConductionConfig.from_toml(shipped("conduction")[name])
    system = PurkinjeSystem.from_config(heart, config)

    times = system.root_times(config)
    assert times.shape == (system.n_candidates,) and system.n_lv >= 3 and system.n_rv >= 3
    assert np.isfinite(times).all() and (times >= 0).all()
    if config.simultaneous:
        assert (times == 0).all()
    else:
        assert (times > 0).all()
    assert system.unreachable == {"lv": 0, "rv": 0}
    for tree in system.trees.values():
        assert np.isfinite(tree.distance_mm[tree.eligible]).all()

    cands = system.candidates
    hit = config.blocked_candidates(system.candidate_ventricle, heart.ab[cands], heart.rt[cands])
    lv = system.candidate_ventricle == 0
    if config.block == "lbbb":
        np.testing.assert_array_equal(hit, lv)
    elif config.block == "rbbb":
        np.testing.assert_array_equal(hit, ~lv)
    elif config.block in ("lafb", "lpfb"):
        assert 0 < hit.sum() < lv.sum() and not hit[~lv].any()  # a fascicle: part of the LV only
    else:
        assert not hit.any()
    assert (~hit).sum() >= 3

    network = system.minimal_network(np.flatnonzero(~hit), config)
    assert system.root_time_error_ms(network) < 1.0

    expected = EXPECTED.get(spec, [])
    assert [(a.rule, a.ventricle, a.field, a.requested) for a in system.adaptations] == expected
    if spec == "crtdemo":
        lowest = float(heart.ab[heart.rv_endocardium].min())
        assert lowest > 0.2  # the need, from the Heart itself
        rv = system.trees[1]
        bottom = float(rv.graph.ab[rv.bundle.path].min())
        assert system.adaptations[0].used == (bottom, bottom) and bottom >= lowest


def test_adapted_rv_septum_on_crtdemo_is_not_an_outlier():
    """crtdemo: the RV septal and paraseptal branches leave from the bundle's lowest node (the
    nearest to the paper's ab <= 0.2), and their times at 2 m/s stay within the RV's other times."""
    heart = _subject("crtdemo")
    config = ConductionConfig.from_toml(shipped("conduction")["pk200"])
    system = PurkinjeSystem.from_config(heart, config)
    rv = system.trees[1]
    names = config.rules.names
    septal = (rv.rule == names.index("rv_septal_paraseptal")) & (rv.kind == BRANCH)
    ribcage = (rv.rule == names.index("rv_ribcage")) & rv.eligible
    lowest = int(rv.bundle.path[np.argmin(rv.graph.ab[rv.bundle.path])])
    assert septal.sum() > 100 and np.all(rv.origin[septal] == lowest)
    t_septal = rv.distance_mm[septal] / config.purkinje_speed
    t_ribcage = rv.distance_mm[ribcage] / config.purkinje_speed
    assert abs(np.median(t_septal) - np.median(t_ribcage)) < 10.0
    assert t_septal.max() < 1.25 * t_ribcage.max()
    assert t_septal.min() >= rv.bundle.distance_mm[-1] / config.purkinje_speed  # after the bundle's end
    t_root = system.root_times(config)[system.candidate_ventricle == 1]
    t_all = rv.distance_mm[rv.eligible] / config.purkinje_speed
    assert t_all.min() <= t_root.min() and t_root.max() <= t_all.max()


def test_purkinje_summary_names_the_adaptation(tmp_path):
    """`purkinfer purkinje crtdemo` builds and its summary.json says how the rule adapted."""
    import json

    from purkinfer.cli import main

    if not (data_root() / "purkinje-learning-crtdemo-biv").is_dir():
        pytest.skip(f"needs purkinje-learning-crtdemo-biv under {data_root()}")
    assert main(["purkinje", "crtdemo", "--config", "pk200", "--out", str(tmp_path)]) == 0
    (adapted,) = json.loads((tmp_path / "summary.json").read_text())["rule_adaptations"]
    assert (adapted["rule"], adapted["field"]) == ("rv_septal_paraseptal", "bundle_ab")
    assert adapted["requested"] == [0.0, 0.2] and adapted["used"][0] > 0.2
