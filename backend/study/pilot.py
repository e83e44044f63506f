"""The study's pilot: learning curves of the positive control (decoder-only) and LoRA r 8, to choose the budget.

    python -m backend.study.pilot --data-root datasets/study --threads 1     # the study's pilot (defaults)

Per (domain, method, seed) one run trains to the largest step of `steps` at a constant learning rate after
warmup (`min_lr_ratio = 1`), evaluating on the validation split at every step of `steps` (`eval_at`), so step k
of a curve is what a k-step run scores. Runs are resumable; each finished curve is written to
<out>/curves/<domain>__<method>__s<seed>.json at once, and <out>/pilot.json / pilot.md are rewritten after each.

The budget is the smallest step at which, on every pilot domain, LoRA beats decoder-only in EVERY seed by more
than the seed spread (the larger of the two methods' max - min over seeds at that step). With no such step the
pilot says so: the encoder adapters cannot be told apart from decoder training at these budgets.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

from backend.config_json import JsonConfig
from backend.data.imageio import write_json
from backend.errors import ConfigError

__all__ = ["PilotConfig", "run_pilot", "choose_budget"]


@dataclass(frozen=True)
class PilotConfig(JsonConfig):
    """The pilot's design.

    Args:
        domains: dataset folder names under the data root (the most shifted domains by the calibrated CKA).
        methods: the positive control and the adapter it must beat.
        seeds: run seeds (paired across methods).
        steps: the learning curve's evaluation steps (the last is the run's length).
        lr: learning rate of the control and of every mask decoder (constant after warmup); warmup: its linear
            warmup steps.
        adapter_lr: the adapter's encoder weights' own rate (None = `lr`), its decoder staying at `lr`, as in the
            study, where every row's decoder trains at the control's chosen rate.
        batch_images, prompts_per_image: training batch; max_train_frames / max_val_frames: data caps.
        weights: base weights ("embedded" = the shipped sam-tiny).
        image_size: the model input side in px (None = the architecture's own, 384 for sam-tiny); the study's.
    """

    domains: tuple[str, ...] = ("textureless", "tabletop")  # the two most shifted by the calibrated CKA
    methods: tuple[str, ...] = ("decoder-only", "lora")
    seeds: tuple[int, ...] = (42, 123)
    steps: tuple[int, ...] = (25, 50, 100, 200)
    lr: float = 3e-4  # the middle of the study's grid (1e-4 / 3e-4 / 1e-3)
    adapter_lr: float | None = None
    warmup: int = 10
    batch_images: int = 1  # the study's batch (SUITES["study"])
    prompts_per_image: int = 8
    max_train_frames: int | None = None
    max_val_frames: int | None = 16
    weights: str = "embedded"
    model: str = "sam-tiny"
    image_size: int | None = 256  # the study's input (see the cost arithmetic above SUITES in backend/study/suite.py)

    _tuples: ClassVar[tuple[str, ...]] = ("domains", "methods", "seeds", "steps")

    def __post_init__(self) -> None:
        if not self.domains or not self.seeds or len(self.methods) != 2:
            raise ConfigError("PilotConfig needs domains, seeds and exactly two methods (control, adapter)")
        if list(self.steps) != sorted(set(self.steps)) or self.steps[0] < 1:
            raise ConfigError(f"PilotConfig.steps must be increasing positive steps, got {self.steps}")
        if self.adapter_lr is not None and not 0 < self.adapter_lr < 1:
            raise ConfigError(f"PilotConfig.adapter_lr must be None or in (0, 1), got {self.adapter_lr}")
        if self.warmup >= self.steps[0]:
            raise ConfigError(f"PilotConfig.warmup ({self.warmup}) must end before the first curve step")


def _finetune_config(cfg: PilotConfig, domain: str, data: Path, method: str, seed: int, work: Path):
    from backend.training.config import AdapterConfig, FinetuneConfig, LossConfig, PromptConfig

    own = cfg.adapter_lr is not None and method != cfg.methods[0] and cfg.adapter_lr != cfg.lr
    lr, decoder_lr = (cfg.adapter_lr, cfg.lr) if own else (cfg.lr, None)
    return FinetuneConfig(
        run_name=f"{method}__{domain}__s{seed}", workspace=str(work), model=cfg.model, weights=cfg.weights,
        image_size=cfg.image_size,
        dataset=str(data), train_split="train", val_split="val", max_train_frames=cfg.max_train_frames,
        max_val_frames=cfg.max_val_frames, steps=cfg.steps[-1], batch_images=cfg.batch_images, lr=lr,
        decoder_lr=decoder_lr, warmup=cfg.warmup, min_lr_ratio=1.0, seed=seed, ckpt_every=max(1, cfg.steps[0]),
        log_every=5,
        eval_at=tuple(cfg.steps), adapter=AdapterConfig(method=method, rank=8),
        loss=LossConfig(edge_weight=0.0), prompts=PromptConfig(prompts_per_image=cfg.prompts_per_image))


_METHOD_KNOBS = {"vera_rank": "vera", "adapter_width": "bottleneck-adapter", "adalora_init_r": "adalora",
                 "adalora_target_r": "adalora", "orth_reg_weight": "adalora"}


def _same_run(config: dict) -> dict:
    """What makes two curves the same run: the config without where its run folder lives, with the dataset named
    by its folder (an --out or --data-root given as an absolute or a relative path names the same pilot), and without
    the adapter knobs of other methods (a changed VeRA default does not redo a LoRA curve)."""
    from backend.training.config import FinetuneConfig

    config = FinetuneConfig.from_dict(config).to_dict() if config else {}  # older curves: new fields' defaults
    out = {k: v for k, v in config.items() if k != "workspace"}
    out["dataset"] = str(out.get("dataset", "")).rstrip("/").replace("\\", "/").split("/")[-1]
    ad = dict(out.get("adapter") or {})
    out["adapter"] = {k: v for k, v in ad.items() if _METHOD_KNOBS.get(k, ad.get("method")) == ad.get("method")}
    return out


def choose_budget(curves: dict[str, dict[str, dict[int, dict[int, float]]]], *, control: str,
                  adapter: str) -> dict[str, Any]:
    """The smallest step where `adapter` beats `control` in every seed by more than the seed spread, on every
    domain.

    Args:
        curves: domain -> method -> seed -> step -> validation point mIoU.

    Returns:
        {"step": int | None, "per_step": {step: {domain: {"gain_min", "gain_mean", "spread", "clear"}}}, "rule"}.
    """
    steps = sorted({s for d in curves.values() for m in d.values() for c in m.values() for s in c})
    per_step: dict[int, dict[str, Any]] = {}
    chosen = None
    for step in steps:
        row = {}
        for domain, by_method in curves.items():
            seeds = sorted(set(by_method.get(control, {})) & set(by_method.get(adapter, {})))
            pairs = [(by_method[control][s].get(step), by_method[adapter][s].get(step)) for s in seeds]
            pairs = [(c, a) for c, a in pairs if c is not None and a is not None]
            if not pairs:
                row[domain] = None
                continue
            gains = [a - c for c, a in pairs]
            spread = max(max(c for c, _ in pairs) - min(c for c, _ in pairs),
                         max(a for _, a in pairs) - min(a for _, a in pairs))
            row[domain] = {"gain_min": min(gains), "gain_mean": sum(gains) / len(gains), "spread": spread,
                           "n_seeds": len(pairs), "clear": len(pairs) >= 2 and min(gains) > spread}
        per_step[step] = row
        if chosen is None and row and all(v is not None and v["clear"] for v in row.values()):
            chosen = step
    return {"step": chosen, "per_step": per_step,
            "rule": f"smallest step where {adapter} beats {control} in every seed by more than the seed spread "
                    "(max - min over seeds of either method) on every pilot domain"}


def _markdown(cfg: PilotConfig, curves, choice, base: str, complete: bool = False) -> str:
    rates = f"lr {cfg.lr:g}" if cfg.adapter_lr in (None, cfg.lr) else \
        f"{cfg.methods[1]}'s encoder adapter at lr {cfg.adapter_lr:g}, every mask decoder at {cfg.lr:g},"
    lines = [f"# Pilot: {cfg.methods[0]} vs {cfg.methods[1]} (validation point mIoU), weights `{base}`", "",
             f"{rates} constant after {cfg.warmup} warmup steps; {cfg.max_val_frames or 'all'} validation "
             f"frames; batch {cfg.batch_images} images x "
             f"{cfg.prompts_per_image} prompts; seeds {list(cfg.seeds)}; "
             + (f"a {cfg.image_size} px input (the shipped weights' position embeddings interpolated)."
                if cfg.image_size else "the architecture's own input size."), ""]
    head = "| domain | method | seed | " + " | ".join(f"step {s}" for s in cfg.steps) + " |"
    lines += [head, "|" + "---|" * (3 + len(cfg.steps))]
    for d, by_m in curves.items():
        for m, by_s in by_m.items():
            for s, c in sorted(by_s.items()):
                lines.append(f"| {d} | {m} | {s} | " + " | ".join(f"{c[k]:.3f}" if k in c else "-" for k in cfg.steps)
                             + " |")
    lines += ["", f"Rule: {choice['rule']}.", ""]
    for step, row in choice["per_step"].items():
        cells = "; ".join(f"{d}: gain min {v['gain_min']:+.3f} vs spread {v['spread']:.3f}"
                          + (" (clear)" if v["clear"] else "") for d, v in row.items() if v)
        lines.append(f"- step {step}: {cells}")
    lines += ["", f"**Chosen budget: {choice['step']} steps.**" if choice["step"] else
              "**No step of the grid separates the two methods beyond the seed spread.**" if complete else
              "**No step of the grid separates the two methods beyond the seed spread (yet).**"]
    return "\n".join(lines) + "\n"


def run_pilot(cfg: PilotConfig, *, data_root: Path, out: Path, threads: int | None = None, log=print) -> dict:
    """Run the missing curves (resumable) and write curves/, pilot.json and pilot.md."""
    from backend.models.identity import base_identity
    from backend.training.run import read_curve, run_paths
    from backend.training.trainer import finetune

    out = Path(out)
    base = base_identity(cfg.model, cfg.weights, cfg.image_size)
    write_json(out / "config.json", {"pilot": asdict(cfg), "base": base})
    curves: dict[str, dict[str, dict[int, dict[int, float]]]] = {}
    for domain in cfg.domains:
        data = Path(data_root) / domain
        if not data.is_dir():
            raise ConfigError(f"{data} does not exist: render the pilot's domains first (python -m "
                              "backend.data.synthetic --domain <d> --splits 0.5,0.2,0.3 ...)")
        for seed in cfg.seeds:
            for method in cfg.methods:
                fc = _finetune_config(cfg, domain, data, method, seed, out / "work")
                path = out / "curves" / f"{domain}__{method}__s{seed}.json"
                done = json.loads(path.read_text()) if path.exists() else None
                if done is None or done.get("base") != base or \
                        _same_run(done.get("config") or {}) != _same_run(json.loads(json.dumps(fc.to_dict()))):
                    finetune(fc, threads=threads, evaluate_at_end=False)
                    points = read_curve(run_paths(fc))
                    done = {"domain": domain, "method": method, "seed": seed, "base": base, "config": fc.to_dict(),
                            "curve": [{"step": p["step"], "point_miou": p["eval"]["overall"]["point"]["miou"],
                                       "box_miou": p["eval"]["overall"]["box"]["miou"], "loss": p["loss"]}
                                      for p in points]}
                    write_json(path, done)
                    log(f"{domain} / {method} / seed {seed}: " + ", ".join(
                        f"{p['step']}: {p['point_miou']:.3f}" for p in done["curve"]))
                curves.setdefault(domain, {}).setdefault(method, {})[seed] = {
                    int(p["step"]): float(p["point_miou"]) for p in done["curve"]}
                choice = choose_budget(curves, control=cfg.methods[0], adapter=cfg.methods[1])
                n_done = sum(len(by_s) for by_m in curves.values() for by_s in by_m.values())
                complete = n_done == len(cfg.domains) * len(cfg.methods) * len(cfg.seeds)
                write_json(out / "pilot.json", {"base": base, "config": asdict(cfg), "curves": curves,
                                                "choice": choice, "complete": complete})
                (out / "pilot.md").write_text(_markdown(cfg, curves, choice, base, complete))
    return json.loads((out / "pilot.json").read_text())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m backend.study.pilot", description=__doc__.split("\n\n")[0])
    ap.add_argument("--data-root", type=Path, required=True)
    ap.add_argument("--domains", default="textureless,tabletop")
    ap.add_argument("--seeds", default="42,123")
    ap.add_argument("--steps", default="25,50,100,200")
    ap.add_argument("--lr", type=float, default=3e-4, help="the control's and every mask decoder's rate")
    ap.add_argument("--adapter-lr", type=float, help="the adapter's encoder rate (default: --lr)")
    ap.add_argument("--max-val-frames", type=int, default=16)
    ap.add_argument("--batch-images", type=int, default=1, help="images per step (each decodes 8 prompts)")
    ap.add_argument("--image-size", type=int, default=256,
                    help="model input side in px (the study's 256; 0 = the architecture's own)")
    ap.add_argument("--out", type=Path, default=Path("bench/results/experiments/study/pilot"))
    ap.add_argument("--threads", type=int)
    a = ap.parse_args(argv)
    cfg = PilotConfig(domains=tuple(a.domains.split(",")), seeds=tuple(int(s) for s in a.seeds.split(",")),
                      steps=tuple(int(s) for s in a.steps.split(",")), lr=a.lr, adapter_lr=a.adapter_lr,
                      max_val_frames=a.max_val_frames,
                      batch_images=a.batch_images, image_size=a.image_size or None)
    res = run_pilot(cfg, data_root=a.data_root, out=a.out, threads=a.threads)
    print((a.out / "pilot.md").read_text())
    return 0 if res else 1


if __name__ == "__main__":
    raise SystemExit(main())
