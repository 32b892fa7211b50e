"""A monodomain run interrupted and continued from its checkpoint is bit-identical to an
uninterrupted one; a checkpoint from another set-up is refused with the field named."""

import numpy as np
import pytest
import torch

from purkinfer.errors import ConfigError
from purkinfer.monodomain import Conductivity, MonodomainSolver, VoxelGrid, box, get_cell_model
from purkinfer.monodomain import timeloop as loop_module


def _solver(dt=0.05):
    grid = VoxelGrid.box((8.0, 3.0, 2.0), 0.5)
    stim = box(grid, (0, 0, 0), (1.0, 1.0, 1.0), start=1.0, duration=2.0, amplitude=50.0)
    return MonodomainSolver(grid, get_cell_model("bueno_orovio:endo"), Conductivity(0.3, 0.15, 0.15), [stim], dt=dt)


class Interrupted(Exception):
    pass


def interrupt_after(monkeypatch, module, saves: int):
    """Make ``module``'s checkpoint writer raise :class:`Interrupted` after ``saves`` real saves;
    returns the original writer."""
    save = module._save_checkpoint
    calls = []

    def save_then_stop(path, data):
        save(path, data)
        calls.append(data["k"])
        if len(calls) == saves:
            raise Interrupted

    monkeypatch.setattr(module, "_save_checkpoint", save_then_stop)
    return save


def test_an_interrupted_run_continues_bit_identically(tmp_path, monkeypatch):
    kw = {"vm_every": 1.0, "trace_cells": [0, 5], "stop_when_quiet": 5.0}
    whole = _solver().run(40.0, **kw)
    ckpt = tmp_path / "run.ckpt"
    save = interrupt_after(monkeypatch, loop_module, 300)  # 15 ms in: the front halfway
    with pytest.raises(Interrupted):
        _solver().run(40.0, checkpoint=ckpt, checkpoint_every_s=0.0, **kw)
    assert ckpt.is_file()
    monkeypatch.setattr(loop_module, "_save_checkpoint", save)
    resumed = _solver().run(40.0, checkpoint=ckpt, checkpoint_every_s=3600.0, **kw)
    assert not ckpt.exists()  # a finished run removes its checkpoint
    assert resumed.steps == whole.steps and resumed.t_end == whole.t_end
    assert torch.equal(torch.as_tensor(resumed.activation_times), torch.as_tensor(whole.activation_times))
    assert torch.equal(resumed.state, whole.state)
    assert (resumed.vm == whole.vm).all() and (resumed.traces == whole.traces).all()
    assert (resumed.vm_times == whole.vm_times).all()


def test_a_checkpoint_of_another_set_up_is_refused(tmp_path, monkeypatch):
    ckpt = tmp_path / "run.ckpt"
    save = interrupt_after(monkeypatch, loop_module, 1)
    with pytest.raises(Interrupted):
        _solver().run(10.0, checkpoint=ckpt, checkpoint_every_s=0.0)
    monkeypatch.setattr(loop_module, "_save_checkpoint", save)
    with pytest.raises(ConfigError, match="dt"):
        _solver(dt=0.025).run(10.0, checkpoint=ckpt)
    other = _solver()
    other_sigma = MonodomainSolver(other.grid, other.model, Conductivity(0.3, 0.2, 0.15), [], dt=0.05)
    with pytest.raises(ConfigError, match="conductivity"):
        other_sigma.run(10.0, checkpoint=ckpt)
    ckpt.write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="checkpoint"):
        _solver().run(10.0, checkpoint=ckpt)


def _coupled(dt=0.02):
    from purkinfer.monodomain import CoupledSolver, PurkinjeDomain
    from purkinfer.monodomain.stimuli import Stimulus

    grid = VoxelGrid.box((3.0, 3.0, 1.5), 0.5)
    dom = PurkinjeDomain.cable((1.5, 1.5, 5.0), (1.5, 1.5, 1.6), dx=0.1, sigma=1.0)
    return CoupledSolver(
        grid,
        get_cell_model("bueno_orovio:endo"),
        Conductivity.isotropic(0.2),
        dom,
        get_cell_model("bueno_orovio:endo"),
        r_pmj=50.0,
        n_pmj=4,
        dt=dt,
        stimuli=[box(grid, (0, 0, 0), (1.0, 1.0, 1.5), 0.0, 2.0, 50.0)],
        purkinje_stimuli=[Stimulus(np.arange(10), 0.0, 2.0, 100.0)],
    )


def test_an_interrupted_coupled_run_continues_bit_identically(tmp_path, monkeypatch):
    whole = _coupled().run(12.0, vm_every=1.0)
    assert np.isfinite(whole.tissue_activation).all() and np.isfinite(whole.purkinje_activation).any()
    ckpt = tmp_path / "coupled.ckpt"
    save = interrupt_after(monkeypatch, loop_module, 250)
    with pytest.raises(Interrupted):
        _coupled().run(12.0, vm_every=1.0, checkpoint=ckpt, checkpoint_every_s=0.0)
    monkeypatch.setattr(loop_module, "_save_checkpoint", save)
    resumed = _coupled().run(12.0, vm_every=1.0, checkpoint=ckpt)
    assert not ckpt.exists()
    assert resumed.steps == whole.steps
    for name in ("tissue_activation", "purkinje_activation", "vm_tissue", "vm_purkinje"):
        assert (getattr(resumed, name) == getattr(whole, name)).all(), name
    assert torch.equal(resumed.tissue_state, whole.tissue_state)
    # a checkpoint of another time step is refused, naming the field
    interrupt_after(monkeypatch, loop_module, 1)
    with pytest.raises(Interrupted):
        _coupled().run(12.0, checkpoint=ckpt, checkpoint_every_s=0.0)
    monkeypatch.setattr(loop_module, "_save_checkpoint", save)
    with pytest.raises(ConfigError, match="dt"):
        _coupled(dt=0.01).run(12.0, checkpoint=ckpt)
