"""Hook-based collection on a real random sam-tiny: streamed per-seed results equal CKA of the full activations."""

import copy

import numpy as np
import pytest
import torch
from peft import LoraConfig, get_peft_model

from backend.analysis.cka import domain_cka, linear_cka, mean_shift
from backend.analysis.layer_shift import (AnalysisConfig, analyze_layers, draw_subsets, find_vision_encoder,
                                          model_label, seeds_for)
from backend.analysis.report import DEFINITIONS
from backend.errors import ConfigError, DatasetError, ModelError
from backend.models.preprocess import prepare_image
from backend.models.registry import build_model

torch.set_num_threads(1)


class Frame:
    def __init__(self, rgb):
        self.rgb = rgb


def _images(seed, n, tint=None):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        img = rng.integers(0, 256, size=(40, 52, 3))
        if tint is not None:
            img = img // 4 + np.array(tint)
        out.append(Frame(img.astype(np.uint8)))
    return out


@pytest.fixture(scope="module")
def model():
    """A random sam-tiny at a 128 px input (a 16 x 16 grid): every identity below holds at any input size, and the
    module runs about 9x fewer tokens than at 384 px."""
    from backend.models.resize import at_input_size

    torch.manual_seed(0)
    return at_input_size(build_model("sam-tiny"), 128)


def _activations(model, frames):
    """All block outputs [n_images, tokens, p] per layer, collected the plain way."""
    enc = model.vision_encoder
    outs = {i: [] for i in range(len(enc.layers))}
    hs = [b.register_forward_hook(lambda m, a, o, i=i: outs[i].append(o.reshape(o.shape[0], -1, o.shape[-1])))
          for i, b in enumerate(enc.layers)]
    try:
        with torch.no_grad():
            S = model.config.vision_config.image_size
            enc(torch.stack([prepare_image(f.rgb, S)[0] for f in frames]))
    finally:
        for h in hs:
            h.remove()
    return {i: torch.cat(v).double().numpy() for i, v in outs.items()}


def test_domain_report_equals_cka_of_full_activations(model):
    src, tgt = _images(0, 5), _images(1, 5, tint=(150, 40, 10))
    seeds = (42, 123)
    report = analyze_layers(model, src, tgt, n_images=3, seeds=seeds, batch_size=2, tokens="all", floor=False)
    act_s, act_t = _activations(model, src), _activations(model, tgt)
    sub_s, sub_t = draw_subsets(5, 3, seeds, stream=0), draw_subsets(5, 3, seeds, stream=1)
    assert not all(np.array_equal(a, b) for a, b in zip(sub_s, sub_t))
    assert report.measure == "domain" and report.definition == DEFINITIONS["domain"]
    assert len(report.layers) == 12 and report.model == "random:sam-tiny"
    for ls in report.layers:
        expected = [domain_cka(act_s[ls.layer][s].reshape(-1, 128), act_t[ls.layer][t].reshape(-1, 128))
                    for s, t in zip(sub_s, sub_t)]
        shift = [mean_shift(act_s[ls.layer][s].reshape(-1, 128), act_t[ls.layer][t].reshape(-1, 128))
                 for s, t in zip(sub_s, sub_t)]
        assert ls.per_seed == pytest.approx(expected, abs=1e-9)
        assert ls.value == pytest.approx(np.mean(expected), abs=1e-9)
        assert ls.std == pytest.approx(np.std(expected, ddof=1), abs=1e-9)
        assert ls.mean_shift == pytest.approx(np.mean(shift), abs=1e-9)
        assert ls.n_images == 6 and ls.n_tokens == 6 * model.repsam_spec.grid ** 2
    # the same images through the same model twice score 1 and no shift
    same = analyze_layers(model, src, src, n_images=5, seeds=2, tokens="all", floor=False)
    assert same.values == pytest.approx(np.ones(12), abs=1e-9)
    assert np.allclose([ls.mean_shift for ls in same.layers], 0, atol=1e-12)
    assert any("every seed used all" in n for n in same.notes)


def test_token_subsampling_keeps_the_estimate_close(model):
    src, tgt = _images(2, 4), _images(3, 4, tint=(10, 150, 60))
    full = analyze_layers(model, src, tgt, n_images=4, seeds=1, tokens="all", floor=False)
    sub = analyze_layers(model, src, tgt, n_images=4, seeds=1, tokens_per_image=64, tokens="all", floor=False)
    assert sub.layers[0].n_tokens == 8 * 64 and sub.tokens_per_image == 64
    assert not np.allclose(sub.values, full.values)
    assert np.abs(sub.values - full.values).max() < 0.1


def test_paired_locates_the_block_that_moved(model):
    frames = _images(4, 6)
    other = copy.deepcopy(model)
    with torch.no_grad():
        other.vision_encoder.layers[7].mlp.lin2.weight.mul_(-3.0)
    report = analyze_layers(model, frames, measure="paired", other=other, n_images=4, seeds=2, tokens="all")
    assert report.measure == "paired" and report.definition == DEFINITIONS["paired"]
    assert report.values[:7] == pytest.approx(np.ones(7), abs=1e-9)
    assert report.values[7] < 0.999 and np.all(report.values[7:] < 0.999)
    # streamed debiased value equals debiased CKA on the collected activations of the seed's subset
    deb = analyze_layers(model, frames, measure="paired", other=other, n_images=4, seeds=(42,), debiased=True,
                         tokens="all")
    sub = draw_subsets(6, 4, (42,))[0]
    a, b = _activations(model, frames), _activations(other, frames)
    for layer in (0, 7, 11):
        want = linear_cka(a[layer][sub].reshape(-1, 128), b[layer][sub].reshape(-1, 128), debiased=True)
        assert deb.layers[layer].value == pytest.approx(want, abs=1e-8)
    assert deb.definition == DEFINITIONS["paired-debiased"]
    # a model compared with itself (one instance, or two copies of it): exactly 1 in every block
    assert analyze_layers(model, frames, measure="paired", other=model, n_images=3, seeds=1).values == \
        pytest.approx(np.ones(12), abs=1e-9)
    assert analyze_layers(model, frames, measure="paired", other=copy.deepcopy(model), n_images=3,
                          seeds=2).values == pytest.approx(np.ones(12), abs=1e-9)


def _valid(act, frames, model):
    """Block activations restricted to the tokens of patches not wholly in the padding: [n, k, p]."""
    from backend.analysis.taps import select_tokens
    from backend.models.preprocess import geometry

    spec = model.config.vision_config
    idx = select_tokens(geometry(frames[0].rgb.shape[:2], spec.image_size), spec.patch_size, tokens="valid",
                        keep=None, seed=0, stream=0, image=0)
    return {k: v[:, idx] for k, v in act.items()}, len(idx)


def test_floor_and_valid_tokens_equal_the_plain_computation(model):
    from backend.analysis.images import draw_domain_subsets

    src, tgt = _images(6, 8), _images(7, 4, tint=(150, 40, 10))  # 40 x 52 frames: the bottom rows are padding
    seeds = (42, 123)
    report = analyze_layers(model, src, tgt, n_images=3, seeds=seeds, batch_size=3)
    subs = draw_domain_subsets(8, 4, 3, seeds)
    (act_s, k), (act_t, _) = _valid(_activations(model, src), src, model), _valid(_activations(model, tgt), tgt, model)
    assert k < model.repsam_spec.grid ** 2 and report.tokens == "valid" and report.has_floor
    for ls in report.layers:
        flat = lambda a, idx: a[ls.layer][idx].reshape(-1, 128)  # noqa: E731
        want = [domain_cka(flat(act_s, a), flat(act_t, t)) for a, t in zip(subs.a, subs.t)]
        floor = [domain_cka(flat(act_s, a), flat(act_s, b)) for a, b in zip(subs.a, subs.b)]
        assert ls.per_seed == pytest.approx(want, abs=1e-9)
        assert ls.floor_per_seed == pytest.approx(floor, abs=1e-9)
        assert ls.shift == pytest.approx(np.mean(np.array(floor) - np.array(want)), abs=1e-9)
        assert ls.n_tokens == 6 * k and ls.shifted is not None
    assert report.floor_test and "Holm" in report.floor_test
    assert any("share images" in n for n in report.notes)  # 8 source images cannot give 2 x 2 x 3 disjoint ones


def test_mismatched_sizes_warn(model):
    small = [Frame(f.rgb[:20, :26]) for f in _images(8, 6)]
    report = analyze_layers(model, small, _images(9, 3), n_images=2, seeds=2)
    assert report.image_sizes == {"source": [[20, 26]], "target": [[40, 52]]}
    assert len(report.warnings) == 1 and "26x20" in report.warnings[0] and "52x40" in report.warnings[0]
    assert analyze_layers(model, _images(10, 6), _images(11, 3), n_images=2, seeds=2).warnings == ()


def test_models_behind_wrappers_and_labels(model):
    peft_model = get_peft_model(copy.deepcopy(model), LoraConfig(r=2, target_modules=["qkv"]))
    assert find_vision_encoder(peft_model) is peft_model.base_model.model.vision_encoder

    class Holder:
        def __init__(self, m):
            self.model = m

    assert find_vision_encoder(Holder(model)) is model.vision_encoder
    assert model_label(Holder(model)) == "random:sam-tiny"
    pretrained = copy.deepcopy(model)
    pretrained.repsam_pretrained = True
    assert model_label(pretrained) == "sam-tiny"
    with pytest.raises(ModelError, match="SAM model"):
        find_vision_encoder(torch.nn.Linear(2, 2))


def test_errors_name_the_fix(model, tmp_path):
    frames = _images(5, 3)
    with pytest.raises(ConfigError, match="other="):
        analyze_layers(model, frames, measure="paired")
    with pytest.raises(ConfigError, match="target="):
        analyze_layers(model, frames, None)
    with pytest.raises(DatasetError, match="does not exist"):
        analyze_layers(model, tmp_path / "nope", frames)
    with pytest.raises(DatasetError, match="at least 4 source images"):
        analyze_layers(model, frames[:1], frames)
    with pytest.raises(DatasetError, match="at least 2 images"):
        analyze_layers(model, frames[:1], frames, floor=False)
    with pytest.raises(ConfigError, match="seeds"):
        AnalysisConfig(seeds=(1, 1))
    with pytest.raises(ConfigError, match="debiased"):
        AnalysisConfig(debiased=True)
    cfg = AnalysisConfig(measure="paired", n_images=7, seeds=(1, 2), tokens_per_image=5, debiased=True)
    assert AnalysisConfig.from_dict(cfg.to_dict()) == cfg
    assert seeds_for(7) == (42, 123, 456, 789, 1024, 2000, 2001)


def test_one_source_several_targets_reuses_the_source_moments(model):
    src, t1, t2 = _images(12, 8), _images(13, 4, tint=(150, 40, 10)), _images(14, 4, tint=(10, 150, 40))
    totals = []
    cache: dict = {}
    got = [analyze_layers(model, src, t, n_images=2, seeds=2, source_cache=cache,
                          progress=lambda done, total: totals.append(total)) for t in (t1, t2)]
    alone = [analyze_layers(model, src, t, n_images=2, seeds=2) for t in (t1, t2)]
    for a, b in zip(got, alone):
        assert a.values == pytest.approx(b.values, abs=1e-12)
        assert [ls.floor for ls in a.layers] == pytest.approx([ls.floor for ls in b.layers], abs=1e-12)
    assert len(cache) == 1 and totals[-1] < totals[0]  # the second target ran only its own images
