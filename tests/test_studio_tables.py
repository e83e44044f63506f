"""docs/results.md's Studio interaction section comes from the benches' JSON and says whether each goal is met."""

from __future__ import annotations

import json

from tests.fixtures.scripts import load_script

MACHINE = {"cpu": "AMD EPYC", "cpus": 2, "load_avg": [1.0, 1.0, 1.0], "chromium": "150"}


def _write(tmp_path, name, d):
    (tmp_path / f"{name}.json").write_text(json.dumps(d))


def _compare(before: float, this: float) -> dict:
    r = {"before": {"cached_click_p50_ms": before}, "this": {"cached_click_p50_ms": this},
         "ratio_cached_p50": this / before}
    return {"command": "python bench/bench_studio_compare.py --before /tmp/b", "machine": MACHINE,
            "commits": {"before": "1de1ab8", "this": "abc1234"}, "rounds": [r], "ratio_cached_p50": this / before,
            "goal": 0.75, "met": this / before <= 0.75}


def _first(first_ms: float, cached: list[float]) -> dict:
    click = {"ms": 0.0}
    return {"command": "python bench/bench_first_click.py", "machine": MACHINE, "viewport": [1280, 720],
            "runs": [{"start_to_url_s": 1.0, "url_to_clickable_s": 20.0, "first_click": {"ms": first_ms},
                      "cached_clicks": [{"ms": c} for c in cached], "corrective_click": click,
                      "start_to_first_masks_s": 30.0}]}


def test_the_section_states_each_goal_from_the_numbers(tmp_path):
    mod = load_script("studio_tables")
    mod.RESULTS = tmp_path
    assert mod.section() == []  # nothing measured yet: no section
    _write(tmp_path, "bench_studio_compare", _compare(480.0, 360.0))
    _write(tmp_path, "bench_first_click", _first(900.0, [400.0, 500.0, 600.0]))
    _write(tmp_path, "bench_click_path", {"command": "python bench/bench_click_path.py", "machine": MACHINE,
                                          "frame_size": [640, 480], "models": ["sam-tiny"], "hops": 7,
                                          "chain": ["repsam_ui.viewport.Viewport.on_click"],
                                          "clicks": [{"segment": 1, "score_mask": 0, "overlay_mask": 4}]})
    text = "\n".join(mod.section())
    assert text.startswith("## Studio interaction")
    assert "**0.75×** (goal ≤ 0.75×: met)" in text and "`1de1ab8`" in text
    assert "**1.80×** a cached one" in text and "a cached click 0.50 s" in text  # 900 / median(400, 500, 600)
    assert "**7 project functions**" in text and "segment 1, score_mask 0, overlay_mask 4" in text
    _write(tmp_path, "bench_studio_compare", _compare(480.0, 470.0))
    assert "(goal ≤ 0.75×: not met)" in "\n".join(mod.section())
