"""`backend.config_cli`: argparse flags generated from a dataclass config's fields, and the CLIs built on it."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from backend.config_cli import Flag, add_config_flags, comma_ints, config_values, field_help, flag_fields, merge_values
from backend.config_json import JsonConfig, require_int


@dataclass
class Inner(JsonConfig):
    weight: float = field(default=0.5, metadata={"help": "inner weight"})


@dataclass
class ToyConfig(JsonConfig):
    steps: int = field(default=10, metadata={"help": "optimisation steps"})
    lr: float = field(default=1e-3, metadata={"help": "learning rate (100% = 1)"})
    name: str = field(default="run", metadata={"help": "run name"})
    mode: Literal["fast", "slow"] = field(default="fast", metadata={"help": "speed"})
    kind: str = field(default="a", metadata={"help": "kind", "choices": ("a", "b")})
    depth: bool = field(default=False, metadata={"help": "use depth"})
    bf16: bool = field(default=True, metadata={"help": "bf16 autocast"})
    limit: int | None = field(default=None, metadata={"help": "cap"})
    root: Path = field(default=Path("data"), metadata={"help": "data folder"})
    models: tuple[str, ...] = field(default=("m",), metadata={"help": "a model (repeatable)"})
    inner: Inner = field(default_factory=Inner, metadata={"help": "nested"})
    _nested = {"inner": Inner}

    def __post_init__(self) -> None:
        require_int(self.steps, "ToyConfig", "steps", lo=1, hi=100)
        if isinstance(self.inner, dict):
            self.inner = Inner.from_dict(self.inner)


def _parser(**kw) -> tuple[argparse.ArgumentParser, dict[str, str]]:
    p = argparse.ArgumentParser(prog="toy", exit_on_error=True)
    return p, add_config_flags(p, ToyConfig, **kw)


def test_one_flag_per_scalar_field_with_its_type_default_and_help():
    p, dests = _parser()
    assert set(dests.values()) == {"steps", "lr", "name", "mode", "kind", "depth", "bf16", "limit", "root", "models"}
    a = p.parse_args([])
    assert ToyConfig(**config_values(a, dests)) == ToyConfig()
    a = p.parse_args(["--steps", "7", "--lr", "0.5", "--limit", "3", "--root", "/x", "--name", "n"])
    assert (a.steps, a.lr, a.limit, a.root, a.name) == (7, 0.5, 3, Path("/x"), "n")
    text = p.format_help()
    for flag, help_text in (("--steps", "optimisation steps (default: 10)"), ("--lr", "(100% = 1)"),
                            ("--root", "data folder (default: data)"), ("--depth, --no-depth", "use depth")):
        assert flag in text and help_text in " ".join(text.split()), flag
    assert field_help(ToyConfig, "inner.weight") == "inner weight"


def test_bools_are_flag_pairs_choices_come_from_literal_or_metadata_and_tuples_repeat():
    p, dests = _parser()
    a = p.parse_args(["--depth", "--no-bf16", "--mode", "slow", "--kind", "b", "--models", "x", "--models", "y"])
    cfg = ToyConfig(**config_values(a, dests))
    assert (cfg.depth, cfg.bf16, cfg.mode, cfg.kind, cfg.models) == (True, False, "slow", "b", ("x", "y"))
    assert ToyConfig(**config_values(p.parse_args([]), dests)).models == ("m",)  # absent: the field's default


@pytest.mark.parametrize("argv, says", [(["--mode", "medium"], "invalid choice: 'medium'"),
                                        (["--kind", "c"], "invalid choice: 'c'"),
                                        (["--steps", "many"], "invalid int value: 'many'"),
                                        (["--lr", "fast"], "invalid float value"),
                                        (["--stepz", "3"], "unrecognized arguments")])
def test_a_bad_value_is_argparses_error(argv, says, capsys):
    p, _ = _parser()
    with pytest.raises(SystemExit) as e:
        p.parse_args(argv)
    assert e.value.code == 2 and says in capsys.readouterr().err


def test_overrides_nested_paths_and_flags_laid_over_a_config():
    p, dests = _parser(paths=["steps", "inner.weight", "models", "limit"], defaults=False,
                       flags={"inner.weight": Flag("--w", help="the weight"), "models": Flag("--model"),
                              "limit": Flag(type=lambda s: None if s == "all" else int(s))})
    assert "the weight" in p.format_help() and "(default" not in p.format_help()
    a = p.parse_args(["--w", "2.5", "--model", "q"])
    assert config_values(a, dests) == {"inner": {"weight": 2.5}, "models": ("q",)}  # absent flags: not given
    base = ToyConfig(steps=5, inner=Inner(weight=1.0)).to_dict()
    cfg = ToyConfig.from_dict(merge_values(base, config_values(a, dests)))
    assert (cfg.steps, cfg.inner.weight, cfg.models) == (5, 2.5, ("q",))
    assert config_values(p.parse_args(["--limit", "all"]), dests, keep_none=True) == {"steps": None,
                                                                                      "inner": {"weight": None},
                                                                                      "limit": None}
    assert flag_fields(ToyConfig, ["steps"]) == {"steps": "steps"}
    with pytest.raises(TypeError, match="no field 'nope'"):
        add_config_flags(argparse.ArgumentParser(), ToyConfig, ["nope"])
    with pytest.raises(TypeError, match="no field 'lrr'"):  # an override's typo
        add_config_flags(argparse.ArgumentParser(), ToyConfig, ["steps"], flags={"lrr": Flag("--x")})
    assert comma_ints("5, 10,") == (5, 10)
    with pytest.raises(argparse.ArgumentTypeError):
        comma_ints("5,x")


def test_training_cli_flags_are_finetune_config_fields_and_the_documented_commands_parse():
    from backend.training.__main__ import _parser as train_parser
    from backend.training.__main__ import build_config

    p = train_parser()
    cfg = build_config(p.parse_args(["--method", "repsam", "--ranks", '{"0": 16, "1": 16, "11": 4}', "--depth",
                                     "--dataset", "DIR", "--eval-at", "5,10", "--no-bf16", "--decoder-lr", "1e-3"]))
    assert (cfg.adapter.method, cfg.adapter.ranks, cfg.depth.enabled, cfg.dataset) == ("repsam", {0: 16, 1: 16, 11: 4},
                                                                                      True, "DIR")
    assert (cfg.eval_at, cfg.bf16, cfg.decoder_lr, cfg.lr) == ((5, 10), False, 1e-3, 1e-4)  # untouched: the default
    cfg = build_config(p.parse_args("--dataset toy --method lora --rank 8 --steps 200 --weights random".split()))
    assert (cfg.adapter.rank, cfg.steps, cfg.weights) == (8, 200, "random")
    text = " ".join(p.format_help().split())
    for flag in ("--image-size", "--max-val-frames", "--edge-weight", "--vera-rank", "--adapter-width", "--run-name",
                 "--grad-accum", "--batch-images", "--warmup", "--base-seed"):
        assert flag in text, flag
    assert "optimisation steps (ignored when epochs is set)" in text  # the field's own help


def test_evaluation_worker_and_app_flags_come_from_their_configs():
    import app
    from backend.evaluation.__main__ import build_parser
    from backend.jobs.worker import _parse

    a = build_parser().parse_args(["--model", "sam-tiny", "--model", "run", "--dataset", "d", "--split", "all",
                                   "--out", "o", "--prompt", "clicks", "--max-clicks", "5", "--min-area", "9"])
    assert (a.model, a.split, a.prompt, a.max_clicks, a.min_area) == (["sam-tiny", "run"], None, "clicks", 5, 9)
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--dataset", "d", "--out", "o"])  # --model is required
    config, _ = _parse(["--workspace", "w", "--concurrency", "2", "--cancel-grace", "1.5", "--data-root", "/d1",
                        "--data-root", "/d2", "--executor", "ray"])
    assert (config.concurrency, config.cancel_grace_s, config.data_roots, config.executor) == (
        2, 1.5, (str(Path("/d1").resolve()), str(Path("/d2").resolve())), "ray")
    a = app.parse_args(["--no-merged-adapters", "--backend", "onnxruntime", "--max-points", "5000"])
    assert (a.merged_adapters, a.backend, app.studio_config(a).max_display_points) == (False, "onnxruntime", 5000)
