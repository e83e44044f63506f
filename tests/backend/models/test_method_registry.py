"""The method registry (backend.models.methods): every method resolves, an unknown name is refused with the choices,
configs validate without torch, and adding a method is one file: a method defined in this test trains and reloads
through the project's own trainer and run folder."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import backend
import backend.models.methods as registry
from backend.errors import ConfigError
from backend.models.adapter_config import AdapterConfig
from backend.models.methods import METHODS, PEFT_METHODS, Method, get_method, method_names, register
from backend.models.methods.common import load_tensors, save_tensors
from backend.training.config import FinetuneConfig
from backend.training.model import build_base
from backend.training.run import load_run
from backend.training.trainer import finetune
from tests.backend.training.conftest import tiny_config


def test_every_method_resolves_to_itself_with_a_unique_label():
    assert len(METHODS) >= 10 and METHODS[0] == "zero-shot"
    labels = set()
    for name in METHODS:
        m = get_method(name)
        assert isinstance(m, Method) and m.name == name and m.label not in labels
        labels.add(m.label)
    assert set(PEFT_METHODS) == {n for n in METHODS if get_method(n).peft} == {"lora", "repsam", "dora", "adalora",
                                                                                "vera"}
    assert {"bottleneck-adapter", "sam-adapter-chen"} <= set(METHODS)


def test_an_unknown_method_is_a_config_error_naming_the_choices():
    with pytest.raises(ConfigError, match=r"unknown adaptation method 'lorra'.*lora.*sam-adapter-chen"):
        get_method("lorra")
    with pytest.raises(ConfigError, match=r"AdapterConfig\.method must be one of .*bottleneck-adapter"):
        AdapterConfig(method="lorra")
    with pytest.raises(ConfigError, match="ranks"):  # a method's own validation (RepSAM needs its plan)
        AdapterConfig(method="repsam")


def test_the_legacy_name_sam_adapter_still_reads_as_the_bottleneck_adapter():
    saved = {"method": "sam-adapter", "rank": 8, "ranks": None, "alpha_ratio": 2.0, "vera_rank": None,
             "adapter_width": 24, "adalora_init_r": 12, "adalora_target_r": 8, "orth_reg_weight": 0.5,
             "targets": ["qkv", "proj"], "train_decoder": True, "dropout": 0.0}  # a run written before the registry
    cfg = AdapterConfig.from_dict(saved)
    assert cfg.method == "bottleneck-adapter" and get_method(cfg.method).label == "bottleneck adapter"
    assert cfg.to_dict() == {**saved, "method": "bottleneck-adapter"}  # its JSON is unchanged but for the name


def test_the_registry_and_the_configs_import_without_torch():
    code = ("import sys, backend.models.methods as m, backend.training.config as c; "
            "c.FinetuneConfig(dataset='toy', adapter=c.AdapterConfig(method='sam-adapter-chen')); "
            "print(len(m.METHODS), sorted(x for x in ('torch', 'peft', 'numpy') if x in sys.modules))")
    env = {**os.environ, "PYTHONPATH": str(Path(backend.__file__).resolve().parent.parent)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [str(len(METHODS)), "[]"]


class NeckTune(Method):
    """A test method: trains the vision encoder's neck (its two convs and norms) and the mask decoder, and records
    its hooks' calls."""

    name = "test-neck-tune"
    label = "neck tuning (test)"

    def __init__(self) -> None:
        self.steps: list[int] = []
        self.losses = 0

    def attach(self, model, cfg, *, total_steps):
        for p in [*model.vision_encoder.neck.parameters(), *model.mask_decoder.parameters()]:
            p.requires_grad_(True)
        return model

    def encoder_params(self, cfg, shapes):
        raise ConfigError("the neck's size does not follow the attention shapes")

    def extra_loss(self, model, cfg):
        self.losses += 1
        reg = sum(p.square().sum() for p in model.vision_encoder.neck.parameters())
        return 1e-6 * reg, {"neck_l2": float(reg.detach())}

    def after_step(self, model, step):
        self.steps.append(step)

    def save(self, model, cfg, directory):
        directory.mkdir(parents=True, exist_ok=True)
        save_tensors(model.vision_encoder.neck.state_dict(), directory / "neck.safetensors")
        save_tensors(model.mask_decoder.state_dict(), directory / "mask_decoder.safetensors")
        return directory

    def load(self, base, cfg, directory):
        base.vision_encoder.neck.load_state_dict(load_tensors(directory / "neck.safetensors"))
        base.mask_decoder.load_state_dict(load_tensors(directory / "mask_decoder.safetensors"))
        return base


@pytest.fixture
def neck_tune():
    method = register(NeckTune())
    yield method
    registry._REGISTRY.pop(method.name)  # noqa: SLF001 - the test's method leaves the registry as it found it


@pytest.mark.slow
def test_adding_a_method_is_one_class_registered(tmp_path, neck_tune):
    torch.set_num_threads(1)
    assert neck_tune.name in method_names() and neck_tune.name not in METHODS  # METHODS: the shipped ones
    cfg = tiny_config(tmp_path, run_name="neck", steps=2, image_size=128, adapter=AdapterConfig(method=neck_tune.name))
    assert FinetuneConfig.from_dict(json.loads(cfg.to_json())) == cfg
    res = finetune(cfg, evaluate_at_end=False)
    assert res.completed and res.steps_done == 2
    assert neck_tune.steps == [0, 1] and neck_tune.losses == 2  # the trainer called its hooks once per step
    model = load_run(res.run_dir)
    assert res.trainable["encoder"] == sum(p.numel() for p in model.sam.vision_encoder.neck.parameters())
    log = [json.loads(line) for line in (res.run_dir / "train_log.jsonl").read_text().splitlines()]
    assert all("neck_l2" in r for r in log)
    saved = load_tensors(res.run_dir / "adapter" / "neck.safetensors")
    reloaded = model.sam.vision_encoder.neck.state_dict()
    assert all(torch.equal(reloaded[k], v) for k, v in saved.items())
    untrained = build_base(cfg.model, cfg.weights, image_size=128).vision_encoder.neck.state_dict()
    assert any(not torch.equal(untrained[k], v) for k, v in saved.items())  # the two steps moved the neck
    with pytest.raises(ConfigError, match="already registered"):
        class Other(NeckTune):
            pass

        register(Other())
