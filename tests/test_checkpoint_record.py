"""The network's record in a checkpoint (`rnnpose.models.record`): every configured network round-trips
through plain values, a checkpoint written after the record loads where Hydra cannot be imported, and
one written before it (tests/data/format2_quickstart.ckpt) still loads, through its configuration."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

import rnnpose
from hydra_helpers import REPO, TINY, composed
from rnnpose.checkpoint import export_weights, load_checkpoint, trained_network
from rnnpose.models import OracleField, RefinementLoop
from rnnpose.models.record import RECORD_VERSION, build_network, network_record
from rnnpose.train import train

OLD_CHECKPOINT = REPO / "tests" / "data" / "format2_quickstart.ckpt"
# The network of tests/data/format2_quickstart.ckpt: +experiment=quickstart, TINY and these (0.3 MiB of weights).
NARROW = ["model.field.image_encoder.channels=[8,8,16]", "model.field.image_encoder.output_dim=16",
          "model.field.update_block.hidden_dim=16", "model.field.update_block.context_dim=16",
          "model.field.update_block.motion_dim=16", "model.field.update_block.corr_hidden=[16]",
          "model.field.update_block.flow_hidden=[16,16]", "model.field.update_block.head_dim=16",
          "model.field.context_encoder.widths=[16,16,16]", "model.field.descriptor_3d.widths=[16,16,16]",
          "model.field.descriptor_3d.out_dim=8", "model.field.descriptor_2d.out_dim=8",
          "model.field.descriptor_2d.widths=[8,8,8,8]", "model.field.descriptor_2d.decoder_width=8",
          "model.field.descriptor_2d.head_width=8"]
NO_HYDRA = ("hydra", "omegaconf", "lightning", "pytorch_lightning")


def configured(overrides: list[str], tmp_path: Path):
    with composed("train", overrides, tmp_path) as cfg:
        return instantiate(OmegaConf.to_container(cfg.model, resolve=True))


@pytest.mark.parametrize("overrides", [["model=rnnpose"], ["model=rnnpose_small"], ["ablation=2d_context"],
                                       ["ablation=no_rect", "model.lm_damping=0.5"], ["model/field=dis"],
                                       ["model/field=oracle"]])
def test_every_configured_network_round_trips_through_plain_values(overrides, tmp_path):
    net = configured(overrides, tmp_path)
    record = network_record(net)
    assert record["version"] == RECORD_VERSION and record["class"] == "rnnpose.models.loop.RefinementLoop"
    assert json.loads(json.dumps(record)) == record  # plain values only
    torch.save({"network": record}, tmp_path / "r.pt")
    assert torch.load(tmp_path / "r.pt", weights_only=True)["network"] == record
    again = build_network(record)
    assert type(again.field) is type(net.field) and network_record(again) == record
    ours, theirs = net.state_dict(), again.state_dict()
    assert {k: v.shape for k, v in ours.items()} == {k: v.shape for k, v in theirs.items()}


def test_a_record_builds_only_recorded_rnnpose_classes():
    for path in ("os.system", "rnnpose.checkpoint.load_checkpoint", "rnnpose.models.kpconv.KPConv"):
        with pytest.raises(ValueError, match="rnnpose class|built from records"):
            build_network({"version": RECORD_VERSION, "class": path, "settings": {}})
    with pytest.raises(ValueError, match="version 2"):
        build_network({"version": 2, "class": "rnnpose.models.oracle_field.OracleField", "settings": {}})
    with pytest.raises(TypeError, match="crop_sise"):
        build_network({"version": RECORD_VERSION, "class": "rnnpose.models.loop.RefinementLoop",
                       "settings": {"crop_sise": 64, "field": {"class": "rnnpose.models.oracle_field.OracleField",
                                                                "settings": {}}}})


def test_a_record_written_before_an_option_keeps_the_behaviour_it_was_trained_with(tmp_path):
    net = configured(["model=rnnpose_small", *NARROW], tmp_path)
    record = network_record(net)
    assert record["settings"]["field"]["settings"].pop("coarse_reset") == "resized"
    checkpoint = {"network": record, "state_dict": {f"net.{k}": v for k, v in net.state_dict().items()}}
    assert trained_network(checkpoint).field.coarse_reset.value == "cells"


def test_a_checkpoint_written_before_the_network_record_still_loads():
    """tests/data/format2_quickstart.ckpt: a 1-step quickstart checkpoint written by the code before
    the record (its network rebuilt from the run configuration)."""
    saved = torch.load(OLD_CHECKPOINT, weights_only=True)
    assert "network" not in saved and saved["rnnpose_format"] == 2 and "optimizer_states" in saved
    refiner = rnnpose.Refiner.from_checkpoint(OLD_CHECKPOINT)
    assert (refiner.patch_size, refiner.patch_padding) == (64, 0.5) and refiner.loop.crop_size == 32
    assert refiner.loop.field.update_block.hidden_dim == 16 and refiner.loop.field.coarse_reset.value == "resized"
    for key, value in refiner.loop.state_dict().items():
        assert torch.equal(value, saved["state_dict"][f"net.{key}"]), key


@pytest.fixture(scope="module")
def new_checkpoint(tmp_path_factory):
    """A 1-step quickstart checkpoint of the narrow network, written with its record."""
    run_dir = tmp_path_factory.mktemp("run")
    with composed("train", ["+experiment=quickstart", *TINY, "trainer.max_steps=1", "logger=csv", "evaluate=false",
                            *NARROW], run_dir) as cfg:
        train(cfg)
    return run_dir / "checkpoints" / "last.ckpt"


def test_a_checkpoint_holds_its_network_record(new_checkpoint):
    checkpoint = load_checkpoint(new_checkpoint)
    record = checkpoint["network"]
    assert record["version"] == RECORD_VERSION and record["settings"]["crop_size"] == 32
    assert record["settings"]["field"]["settings"]["update_block"]["settings"]["hidden_dim"] == 16
    assert trained_network(checkpoint).field.coarse_reset.value == "resized"


REFINE_ONCE = """
import sys
for name in {blocked!r}:
    sys.modules[name] = None  # an import of any of them raises ImportError
import torch
from rnnpose import Refiner
from rnnpose.objects import builtin_objects
refiner = Refiner.from_checkpoint({path!r})
refiner.use_objects(builtin_objects(num_points=128, names=["duck"]))
image, K = torch.rand(1, 3, 64, 64), torch.tensor([[[80.0, 0, 32], [0, 80.0, 32], [0, 0, 1]]])
T = torch.eye(4)[None]
T[0, 2, 3] = 0.6
out = refiner.refine_patches(image, K, T, torch.tensor([0]))
assert out.T_m2c.shape == (1, 4, 4) and torch.isfinite(out.T_m2c).all()
print("patch", refiner.patch_size, "crop", refiner.loop.crop_size)
"""


@pytest.mark.parametrize("which", ["written after the record", "exported from one written before",
                                   "written before (with Hydra)"])
def test_a_checkpoint_refines_and_with_a_record_needs_no_hydra(which, request, tmp_path):
    """One sample refined in a fresh process; with a record, one where Hydra, OmegaConf and Lightning
    cannot be imported."""
    blocked = NO_HYDRA
    if which == "written after the record":
        path = request.getfixturevalue("new_checkpoint")
    elif which == "exported from one written before":
        path = export_weights(OLD_CHECKPOINT, tmp_path / "weights.ckpt")
        assert "network" in torch.load(path, weights_only=True)
    elif which == "written before (with Hydra)":
        path, blocked = OLD_CHECKPOINT, ()
    result = subprocess.run([sys.executable, "-c", REFINE_ONCE.format(blocked=blocked, path=str(path))],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "patch 64 crop 32" in result.stdout


def test_importing_the_refiner_imports_no_config_framework():
    code = ("import sys, rnnpose\nfrom rnnpose import Refiner\nimport rnnpose.checkpoint\n"
            f"print(sorted(m for m in sys.modules if m.split('.')[0] in {NO_HYDRA!r}))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip() == "[]"



class UnrecordedField(OracleField):
    """A field estimator subclass that is not marked @recorded."""


def test_a_network_that_cannot_be_recorded_is_saved_without_its_record():
    from rnnpose.lightning_modules.rnnpose_module import RNNPoseModule
    from rnnpose.losses import RNNPoseLoss

    net = RefinementLoop(field=UnrecordedField(), crop_size=32)
    with pytest.raises(TypeError, match="UnrecordedField cannot be recorded"):
        network_record(net)
    module = RNNPoseModule(net, RNNPoseLoss(), optimizer=torch.optim.Adam)
    checkpoint: dict = {}
    with pytest.warns(UserWarning, match="no network record"):
        module.on_save_checkpoint(checkpoint)
    assert checkpoint == {"rnnpose_format": 2}  # it loads through its run configuration
