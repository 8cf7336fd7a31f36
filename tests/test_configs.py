"""Every option of every config group composes and instantiates; typos fail with Hydra's errors."""

from __future__ import annotations

import functools
import os
import subprocess
import sys

import lightning as L
import pytest
import torch
import trimesh
import yaml
from hydra.errors import ConfigCompositionException, MissingConfigException
from hydra.utils import instantiate
from omegaconf import OmegaConf
from omegaconf.errors import InterpolationToMissingValueError, MissingMandatoryValue

import rnnpose.conf
from hydra_helpers import REPO, TINY, composed, group_options
from rnnpose.ablation import apply_ablations
from rnnpose.geometry.perturb import LMO_COARSE, NoiseMixture, PoseNoise
from rnnpose.hydra_utils import build_refiner, instantiate_datamodule, instantiate_dict, plain
from rnnpose.refiner import BASELINES
from rnnpose.lightning_modules.checkpointing import AtomicCheckpointIO
from rnnpose.lightning_modules.rnnpose_module import RNNPoseModule
from rnnpose.losses import RNNPoseLoss
from rnnpose.models import ContextMode, DISField, OracleField, RecurrentField, RefinementLoop
from rnnpose.models.encoder import ContextEncoder2D

ABLATIONS = group_options("ablation")
QUICK = ["+experiment=quickstart", *TINY]


def _network_and_module(cfg):
    apply_ablations(cfg)
    net = instantiate(cfg.model)
    loss = instantiate(cfg.loss)
    module = instantiate(cfg.module, _partial_=True)(net=net, loss=loss, config=plain(cfg))
    return net, loss, module


@pytest.fixture(scope="module")
def mesh_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("meshes")
    trimesh.creation.box((0.1, 0.06, 0.04)).export(folder / "block.ply")
    trimesh.creation.cylinder(radius=0.03, height=0.1, sections=16).export(folder / "tin.ply")
    return folder


def test_group_folders_hold_the_documented_options():
    experiments = {"quickstart", "lmo_synthetic", "lmo_real", "lmo_ab", "ablation_study"}
    experiments |= {f"ablation_{a}" for a in ABLATIONS if a != "full"}  # +experiment=ablation_<name> for each
    assert experiments == set(group_options("experiment"))
    assert {"synthetic", "synthetic_quickstart", "synthetic_bop", "synthetic_meshes"} <= set(group_options("data"))
    assert {"default", "cpu", "gpu", "ddp", "ddp_cpu"} <= set(group_options("trainer"))
    assert {"wandb", "csv"} <= set(group_options("logger"))
    assert set(group_options("refiner")) == {"learned", *BASELINES}


def test_lmo_ab_is_the_recipe_its_arms_were_trained_with(tmp_path):
    """+experiment=lmo_ab composes what docs/lmo_learning.md's arms spelled out on the command line."""
    spelled = ["+experiment=lmo_synthetic", "perturb@data.train_noise=lmo_mixed", "perturb@data.eval_noise=lmo_coarse",
               "data.val_size=128", "trainer.max_steps=1000", "trainer.max_time=null",
               "callbacks.evaluation.every_n_train_steps=250", "callbacks.evaluation.every_n_minutes=null",
               "callbacks.model_checkpoint.every_n_train_steps=250", "callbacks.model_checkpoint.every_n_minutes=null",
               "logger=csv"]
    trees = []
    for overrides in (["+experiment=lmo_ab"], spelled):
        with composed("train", overrides, tmp_path) as cfg:
            tree = OmegaConf.to_container(cfg, resolve=False)
            trees.append({k: v for k, v in tree.items() if k not in ("task_name", "hydra")})
    assert trees[0] == trees[1]


def test_defaults_are_the_paper_settings(tmp_path):
    with composed("train", [], tmp_path) as cfg:
        choices = OmegaConf.to_container(cfg)  # resolves nothing, checks the tree
        assert "experiment" not in choices
        assert cfg.model.field.update_block.hidden_dim == 128 and cfg.model.num_cycles == 3
        assert cfg.model.num_iterations == 4 and cfg.model.field._target_.endswith("RecurrentField")
        assert cfg.model.crop_size == 240 and cfg.data.patch_size == 320
        assert (cfg.loss.w_ma, cfg.loss.w_corr, cfg.loss.w_desc) == (1.0, 0.5, 1.0)
        assert cfg.module.optimizer.lr == 1e-4 and cfg.trainer.gradient_clip_val == 10.0
        assert cfg.module.scheduler._target_.endswith("CosineSchedule")
        assert cfg.data.objects._target_ == "rnnpose.objects.builtin_objects"
        assert cfg.logger.wandb._target_.endswith("WandbLogger")
        train_noise, eval_noise = instantiate(cfg.data.train_noise), instantiate(cfg.data.eval_noise)
    assert (train_noise.rot_sigma_deg, tuple(train_noise.trans_sigma_m), train_noise.max_angle_deg) == (
        15.0, (0.01, 0.01, 0.05), 45.0)
    assert (eval_noise.rot_sigma_deg, tuple(eval_noise.trans_sigma_m), eval_noise.max_angle_deg) == (
        10.0, (0.03, 0.03, 0.15), None)


@pytest.mark.parametrize("ablation", ABLATIONS)
@pytest.mark.parametrize("model", ["rnnpose", "rnnpose_small"])
def test_ablation_instantiates_for_both_model_sizes(ablation, model, tmp_path):
    with composed("train", [f"model={model}", f"ablation={ablation}"], tmp_path) as cfg:
        loop, loss, module = _network_and_module(cfg)
    assert isinstance(loop, RefinementLoop) and isinstance(loss, RNNPoseLoss) and isinstance(module, RNNPoseModule)
    net = loop.field
    assert isinstance(net, RecurrentField) and net.rectify == (ablation != "no_rect")
    modes = {"2d_context": ContextMode.TWO_D, "no_3d_context": ContextMode.NONE}
    expected_mode = modes.get(ablation, ContextMode.THREE_D)
    assert net.context_mode is expected_mode
    if ablation == "2d_context":
        assert isinstance(net.context_encoder, ContextEncoder2D)
        assert net.context_encoder.hidden_dim == net.hidden_dim
        assert net.context_encoder.context_dim == net.update_block.context_dim
    if ablation == "no_3d_context":
        assert net.context_encoder is None and net.update_block.context_dim == 0
    assert net.similarity.disabled == (ablation == "no_sim_score")
    assert (net.descriptor_3d is None) == (ablation == "no_sim_score")
    assert loss.w_desc == (0.0 if ablation == "no_sim_score" else 1.0)
    assert loss.w_ma == (0.0 if ablation == "no_lma" else 1.0)
    assert loss.w_corr == (0.0 if ablation == "no_corr_loss" else 0.5)


@pytest.mark.parametrize("experiment", group_options("experiment"))
def test_experiment_composes_with_quickstart_and_instantiates(experiment, tmp_path):
    selection = experiment if experiment in ("quickstart", "ablation_study") else f"[quickstart,{experiment}]"
    with composed("train", [f"+experiment={selection}", *TINY], tmp_path) as cfg:
        net, _, module = _network_and_module(cfg)
        trainer = instantiate(cfg.trainer, callbacks=instantiate_dict(cfg.callbacks), logger=False)
    assert cfg.model.field.update_block.hidden_dim == 64  # the small network
    assert isinstance(trainer, L.Trainer) and trainer.max_steps == 2
    if experiment.startswith("ablation_") and experiment != "ablation_study":
        with composed("train", ["+experiment=quickstart", *TINY, f"ablation={experiment.removeprefix('ablation_')}"],
                      tmp_path) as direct:
            apply_ablations(direct)
            assert direct.model == cfg.model and direct.loss == cfg.loss


@pytest.mark.parametrize("overrides", [["ablation=[no_rect,no_lma]"],
                                       ["+experiment=[quickstart,ablation_no_rect,ablation_no_lma]"],
                                       ["+experiment=[quickstart,ablation_no_rect]", "ablation=no_lma"]])
def test_ablations_combine(overrides, tmp_path):
    with composed("train", overrides, tmp_path) as cfg:
        assert set(apply_ablations(cfg)) == {"no_rect", "no_lma"}
        assert cfg.model.field.rectify is False and cfg.loss.w_ma == 0.0
        assert cfg.loss.w_corr == 0.5 and cfg.model.field.context_mode == "3d"  # nothing else switched off


@pytest.mark.parametrize("overrides, named", [
    (["ablation=[2d_context,no_3d_context]"], r"2d_context and no_3d_context contradict .*model\.field\.context_mode"),
    (["ablation=no_sim_score", "loss.w_desc=1.0"], r"no_sim_score sets loss\.w_desc=0\.0, the command line sets "
                                                   r"loss\.w_desc=1\.0"),
    (["ablation=no_3d_context", "model.field.context_encoder.scale=0.2"], r"model\.field\.context_encoder\.scale"),
])
def test_contradicting_ablations_fail_naming_the_keys(overrides, named, tmp_path):
    with composed("train", overrides, tmp_path) as cfg:
        with pytest.raises(ValueError, match=named):
            apply_ablations(cfg)


def test_an_ablation_is_one_key_whatever_the_merge_order(tmp_path):
    """no_3d_context after the small network's own update block: its context_dim is still 0."""
    with composed("train", ["+experiment=[ablation_no_3d_context,quickstart]"], tmp_path) as cfg:
        apply_ablations(cfg)
        net = instantiate(cfg.model)
    assert net.field.context_encoder is None and net.field.update_block.context_dim == 0


SYNTHETIC = {"synthetic", "synthetic_quickstart", "synthetic_bop", "synthetic_meshes", "lmo_realistic", "lmo_heldout"}


@pytest.mark.parametrize("data", group_options("data"))
def test_data_option_instantiates(data, tmp_path, mesh_dir, request):
    needs_sample = data not in {"synthetic", "synthetic_quickstart", "synthetic_meshes"}
    lmo_sample = request.getfixturevalue("lmo_sample") if needs_sample else None  # skips where absent
    if data == "lmo_realistic":  # its photographs and mesh simplification: the `realistic` extra
        for module in ("skimage", "sklearn", "fast_simplification"):
            pytest.importorskip(module)
    if data in SYNTHETIC:
        overrides = [*QUICK, f"data={data}"]
        if data in ("synthetic_bop", "lmo_realistic", "lmo_heldout"):
            overrides += [f"data.objects.models_dir={lmo_sample / 'models'}",
                          f"data.objects.eval_models_dir={lmo_sample / 'models_eval'}", "data.objects.obj_ids=[1,5]"]
        if data == "synthetic_meshes":
            overrides += [f"data.objects.folder={mesh_dir}", "data.objects.symmetric=[tin]"]
    else:  # a real dataset (its own keys): only the batch settings are made tiny
        overrides = ["+experiment=quickstart", *(o for o in TINY if not o.startswith("data.")), f"data={data}",
                     "data.batch_size=2", "data.num_workers=0"]
    with composed("train", overrides, tmp_path) as cfg:
        if "root" in cfg.data:
            cfg.data.root = str(lmo_sample)
        datamodule = instantiate_datamodule(cfg.data)
    loader = datamodule.val_dataloader() if data in SYNTHETIC else datamodule.test_dataloader()
    batch = next(iter(loader))
    assert {"image", "K", "T_init", "T_gt", "obj_index"} <= set(batch)
    names = {"synthetic_bop": ["obj_000001", "obj_000005"], "lmo_heldout": ["obj_000001", "obj_000005"],
             "synthetic_meshes": ["block", "tin"]}.get(data)
    if names:
        assert datamodule.objects.names == names


def test_lmo_heldout_is_the_training_generators_test_split_at_the_real_coarse_noise(lmo_sample, tmp_path):
    """`data=lmo_heldout`: the 8 LM-O models found as data=lmo_sample finds them, 128 test samples at
    lmo_coarse whatever the eval noise, the same samples on every instantiation."""
    overrides = ["data=lmo_heldout", "refiner=identity", "perturb@data.eval_noise=paper_robust"]
    with composed("evaluate", overrides, tmp_path) as cfg:
        assert cfg.data.test_size == 128
        assert instantiate(cfg.data.test_noise) == LMO_COARSE
        assert os.path.samefile(cfg.data.objects.models_dir, f"{lmo_sample}/models")  # the same folder, however spelled
        cfg.data.test_size, cfg.data.num_workers, cfg.data.objects.obj_ids = 2, 0, [1, 5]
        first, second = (instantiate_datamodule(cfg.data) for _ in range(2))
    assert first.objects.names == ["obj_000001", "obj_000005"]
    test, again, val = first.dataset("test"), second.dataset("test"), first.dataset("val")
    assert test.noise == LMO_COARSE and val.noise != LMO_COARSE
    for index in range(2):
        a, b = test[index], again[index]
        assert torch.equal(a["T_init"], b["T_init"]) and torch.equal(a["image"], b["image"])
        assert not torch.equal(a["T_gt"], val[index]["T_gt"])  # the test split, not the val split


@pytest.mark.parametrize("trainer", group_options("trainer"))
def test_trainer_option_composes(trainer, tmp_path):
    with composed("train", [*QUICK, f"trainer={trainer}"], tmp_path) as cfg:
        assert cfg.trainer.gradient_clip_val == 10.0
        if trainer in ("ddp", "gpu") and not torch.cuda.is_available():
            return  # composes; a GPU trainer cannot be built here
        built = instantiate(cfg.trainer, logger=False)
    assert isinstance(built, L.Trainer) and isinstance(built.strategy.checkpoint_io, AtomicCheckpointIO)
    if trainer == "ddp_cpu":
        assert built.num_devices == 2 and built.strategy.process_group_backend == "gloo"


@pytest.mark.parametrize("logger", group_options("logger"))
@pytest.mark.parametrize("callbacks", group_options("callbacks"))
def test_logger_and_callbacks_options_instantiate(logger, callbacks, tmp_path):
    with composed("train", [f"logger={logger}", f"callbacks={callbacks}"], tmp_path) as cfg:
        loggers, built = instantiate_dict(cfg.logger), instantiate_dict(cfg.callbacks)
    assert len(loggers) == (0 if logger == "none" else 1)
    assert len(built) == (0 if callbacks == "none" else 3)


@pytest.mark.parametrize("perturb", group_options("perturb"))
def test_perturb_option_instantiates(perturb, tmp_path):
    with composed("train", [f"perturb@data.eval_noise={perturb}"], tmp_path) as cfg:
        noise = instantiate(cfg.data.eval_noise)
        assert isinstance(noise, NoiseMixture if perturb.endswith("mixed") else PoseNoise)
        if perturb == "lmo_coarse":
            assert noise == LMO_COARSE  # the config and the library's constant are one preset


@pytest.mark.parametrize("refiner", group_options("refiner"))
def test_evaluate_refiner_option_composes(refiner, tmp_path):
    with composed("evaluate", [f"refiner={refiner}"], tmp_path) as cfg:
        if refiner == "learned":  # needs a checkpoint (test_refiner)
            return
        built = build_refiner(cfg, torch.device("cpu"))
    assert built.name == refiner and built.uses_ground_truth == (refiner == "oracle")
    if refiner in ("oracle", "classical"):
        assert isinstance(built.loop.field, {"oracle": OracleField, "classical": DISField}[refiner])
        assert sum(p.numel() for p in built.loop.parameters()) == 0  # no learned parts
    else:
        assert built.loop is None


def test_module_hparams_are_plain_containers(tmp_path):
    with composed("train", QUICK, tmp_path) as cfg:
        _, _, module = _network_and_module(cfg)
    config = module.hparams["config"]
    assert type(config) is dict and config["model"]["_target_"] == "rnnpose.models.loop.RefinementLoop"

    def plain_only(value) -> bool:
        if isinstance(value, dict):
            return all(isinstance(k, str) and plain_only(v) for k, v in value.items())
        if isinstance(value, list):
            return all(plain_only(v) for v in value)
        return value is None or isinstance(value, (str, int, float, bool))

    assert plain_only(dict(module.hparams))


def test_module_rejects_omegaconf_config(tmp_path):
    with composed("train", QUICK, tmp_path) as cfg:
        factory = instantiate(cfg.module, _partial_=True)
        with pytest.raises(TypeError, match="plain dict"):
            factory(net=instantiate(cfg.model), loss=instantiate(cfg.loss), config=cfg)


def _slurm_request(tmp_path, *overrides) -> dict:
    """The resources hydra/launcher=slurm asks for with `overrides`, resolved."""
    with composed("train", ["hydra/launcher=slurm", *overrides], tmp_path):
        from hydra.core.hydra_config import HydraConfig

        launcher = HydraConfig.get().launcher
        return {key: launcher[key] for key in ("nodes", "tasks_per_node", "gpus_per_node", "cpus_per_task", "mem_gb")}


@pytest.mark.parametrize("accelerator, gpus", [(None, 4), ("gpu", 4), ("cpu", None)])
def test_slurm_request_follows_the_trainer(accelerator, gpus, tmp_path, monkeypatch):
    """trainer=ddp on 4 devices: 4 tasks a node, a GPU each unless the trainer runs on the CPU
    (`auto` asks for GPUs where no cluster answers, as here); CPUs from the data workers."""
    monkeypatch.setattr(rnnpose.conf, "cluster_has_gpus", lambda: None)
    extra = [f"trainer.accelerator={accelerator}"] if accelerator else []
    launcher = _slurm_request(tmp_path, "trainer=ddp", "trainer.devices=4", "data.num_workers=5", *extra)
    assert launcher["tasks_per_node"] == 4 and launcher["nodes"] == 1 and launcher["gpus_per_node"] == gpus
    assert launcher["cpus_per_task"] == 6 and launcher["mem_gb"] == 16


def test_slurm_request_of_auto_asks_the_cluster_and_counts_devices(tmp_path, monkeypatch):
    monkeypatch.setattr(rnnpose.conf, "cluster_has_gpus", lambda: False)  # a CPU cluster
    launcher = _slurm_request(tmp_path, "trainer=ddp", "trainer.devices=2", "trainer.num_nodes=2")
    assert launcher["gpus_per_node"] is None and launcher["tasks_per_node"] == 2 and launcher["nodes"] == 2
    quickstart = _slurm_request(tmp_path, "+experiment=quickstart")  # trainer=cpu, one device, one worker
    assert (quickstart["tasks_per_node"], quickstart["gpus_per_node"], quickstart["cpus_per_task"]) == (1, None, 2)
    for devices, count in (("auto", 1), ("[0,1,2]", 3), ("'0,1'", 2)):  # auto: no GPU on this machine
        launcher = _slurm_request(tmp_path, "trainer=ddp", f"trainer.devices={devices}", "trainer.accelerator=cpu")
        assert launcher["tasks_per_node"] == count, devices


@pytest.mark.parametrize("overrides, gpus", [(["+experiment=quickstart"], 0),
                                             (["trainer=ddp", "trainer.devices=auto", "trainer.accelerator=cpu"], 0),
                                             (["trainer=ddp", "trainer.devices=2", "trainer.accelerator=gpu"], 2)])
def test_local_launcher_gives_gpus_as_the_trainer_asks(overrides, gpus, tmp_path):
    with composed("train", ["hydra/launcher=local", *overrides], tmp_path):
        from hydra.core.hydra_config import HydraConfig

        assert HydraConfig.get().launcher.gpus_per_node == gpus


def test_hydra_plugins_compose(tmp_path):
    with composed("train", ["hydra/launcher=slurm", "hydra/sweeper=optuna", "trainer=ddp", "trainer.devices=4",
                            "trainer.num_nodes=2"], tmp_path):
        from hydra.core.hydra_config import HydraConfig

        hydra_cfg = HydraConfig.get()
        assert hydra_cfg.launcher._target_.endswith("SlurmLauncher")
        assert hydra_cfg.launcher.tasks_per_node == 4 and hydra_cfg.launcher.nodes == 2
        assert hydra_cfg.launcher.max_num_timeout > 0
        assert hydra_cfg.sweeper._target_.endswith("OptunaSweeper")


@pytest.mark.parametrize("override, error, name", [
    ("ablation=no_such_ablation", MissingConfigException, "no_such_ablation"),
    ("+experiment=no_such_experiment", MissingConfigException, "no_such_experiment"),
    ("model.no_such_key=1", ConfigCompositionException, "no_such_key"),
    ("trainer.max_stepz=3", ConfigCompositionException, "max_stepz"),
])
def test_typos_fail_with_hydras_error(override, error, name, tmp_path):
    with pytest.raises(error, match=name):
        with composed("train", [override], tmp_path):
            pass


def test_the_objects_node_takes_the_models_folder(tmp_path, lmo_sample):
    with composed("train", [*QUICK, "data=synthetic_bop", f"data.objects.models_dir={lmo_sample / 'models'}",
                            "data.objects.obj_ids=[1]"], tmp_path) as cfg:
        datamodule = instantiate(cfg.data)
    assert datamodule.objects.names == ["obj_000001"]
    with composed("train", ["data=synthetic_bop"], tmp_path) as cfg:
        with pytest.raises((MissingMandatoryValue, InterpolationToMissingValueError), match="data.objects.models_dir"):
            instantiate_datamodule(cfg.data)


def test_optimizer_and_scheduler_are_partial(tmp_path):
    with composed("train", QUICK, tmp_path) as cfg:
        module_partial = instantiate(cfg.module, _partial_=True)
    assert isinstance(module_partial.keywords["optimizer"], functools.partial)
    assert isinstance(module_partial.keywords["scheduler"], functools.partial)


@pytest.mark.parametrize("sweep", ["ablation", "lr_loss"])
def test_wandb_sweep_parameters_are_hydra_overrides(sweep, tmp_path):
    spec = yaml.safe_load((REPO / "sweeps" / f"{sweep}.yaml").read_text())
    assert spec["metric"]["name"] == "test/add_s_0.1d" and "${args_no_hyphens}" in spec["command"]
    fixed = [arg for arg in spec["command"] if arg.startswith("+experiment=")]
    for name, space in spec["parameters"].items():
        value = space["values"][-1] if "values" in space else space["min"]
        with composed("train", [*fixed, f"{name}={value}"], tmp_path) as cfg:
            assert OmegaConf.select(cfg, name) == value or name == "ablation"


def test_wandb_ablation_grid_is_the_ablation_folder():
    spec = yaml.safe_load((REPO / "sweeps" / "ablation.yaml").read_text())
    assert sorted(spec["parameters"]["ablation"]["values"]) == ABLATIONS


@pytest.mark.parametrize("ablation", ABLATIONS)
def test_ablation_carries_its_row_of_the_paper_and_trains_without_it(ablation, tmp_path):
    node = yaml.safe_load((REPO / "conf" / "ablation" / f"{ablation}.yaml").read_text())[ablation]
    paper = node["paper"]
    assert isinstance(paper["row"], int) and paper["label"] and {"linemod", "occlusion_linemod"} & set(paper)
    for figures in (paper.get(test_set) for test_set in ("linemod", "occlusion_linemod")):
        assert figures is None or list(figures) == ["add_s_0.02d", "add_s_0.05d", "add_s_0.1d"]
    with composed("train", [f"ablation={ablation}"], tmp_path) as cfg:
        apply_ablations(cfg)
        assert "paper" not in str(OmegaConf.to_container(cfg.ablation)) and (ablation != "full" or not cfg.ablation)


def test_hparams_search_composes(tmp_path):
    with composed("train", ["+hparams_search=lr_loss", "+experiment=quickstart"], tmp_path) as cfg:
        from hydra.core.hydra_config import HydraConfig

        params = HydraConfig.get().sweeper.params
        assert cfg.optimized_metric == "add_s_0.1d" and HydraConfig.get().sweeper.direction == "maximize"
    for key in params:
        with composed("train", [], tmp_path) as cfg:
            assert OmegaConf.select(cfg, key) is not None


def test_openmp_wait_policy_follows_the_machine_load(monkeypatch):
    from rnnpose import runtime

    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    monkeypatch.setattr(runtime.os, "getloadavg", lambda: (0.1, 0.1, 0.1))
    assert runtime.choose_openmp_wait_policy() == "ACTIVE"
    assert "OMP_WAIT_POLICY" not in os.environ  # this process's choice: a child makes its own
    monkeypatch.setattr(runtime.os, "getloadavg", lambda: (64.0, 64.0, 64.0))
    assert runtime.choose_openmp_wait_policy() == "PASSIVE"
    monkeypatch.setenv("OMP_WAIT_POLICY", "ACTIVE")  # a setting of the user's is kept
    assert runtime.choose_openmp_wait_policy() == "ACTIVE" and os.environ["OMP_WAIT_POLICY"] == "ACTIVE"


def test_a_child_process_chooses_its_own_openmp_wait_policy():
    """An entry point's choice is not passed on to the processes it starts (they may start when
    the machine is busy, beside it)."""
    code = ("import os, subprocess, sys; os.environ.pop('OMP_WAIT_POLICY', None); import rnnpose.runtime; "
            "print(subprocess.run([sys.executable, '-c', 'import os; print(os.environ.get(\"OMP_WAIT_POLICY\"))'], "
            "capture_output=True, text=True).stdout.strip())")
    child = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert child.returncode == 0 and child.stdout.strip() == "None", child.stdout + child.stderr


@pytest.mark.parametrize("entry", ["train", "evaluate", "refine", "diagnose", "bench/__main__"])
def test_entry_points_choose_the_wait_policy_before_torch(entry):
    import ast

    tree = ast.parse((REPO / "src" / "rnnpose" / f"{entry}.py").read_text())
    imports = [node for node in tree.body if isinstance(node, ast.Import | ast.ImportFrom)]
    first = [node for node in imports if getattr(node, "module", None) != "__future__"
             and not (isinstance(node, ast.Import) and node.names[0].name in ("argparse", "os", "sys"))][0]
    assert isinstance(first, ast.Import) and first.names[0].name == "rnnpose.runtime"


def test_held_out_evaluation_follows_the_final_comparison_unless_told_otherwise(tmp_path):
    with composed("train", ["final_baselines=[oracle]", "optimized_metric=auc_add_s"], tmp_path) as cfg:
        assert list(cfg.callbacks.evaluation.baselines) == ["oracle"] and cfg.callbacks.evaluation.monitor == "auc_add_s"
    with composed("train", ["callbacks.evaluation.baselines=[identity]"], tmp_path) as cfg:
        assert list(cfg.callbacks.evaluation.baselines) == ["identity"]
        assert list(cfg.final_baselines) == ["identity", "classical"]
