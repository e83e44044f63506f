"""backend.machine: the description every timing carries."""

from __future__ import annotations

import json

from backend.machine import cpu_name, machine_info


def test_machine_info_names_the_cpu_and_takes_extra_keys():
    info = machine_info(viser="1.1.1", cpus=3)
    assert info["cpu"] == cpu_name() and info["cpu"] and info["cpu"] != "unknown"
    assert info["cpus"] == 3 and info["viser"] == "1.1.1"  # extra keys are added and override
    assert len(info["load_avg"]) == 3 and info["host"]
    json.dumps(info)


def test_cpu_name_reads_proc_cpuinfo_model_name(tmp_path, monkeypatch):
    from pathlib import Path

    import backend.machine as machine

    fake = tmp_path / "cpuinfo"
    fake.write_text("processor\t: 0\nvendor_id\t: X\nmodel name\t: Test CPU 9000 @ 1.0GHz\n")
    real = Path

    monkeypatch.setattr(machine, "Path", lambda p: fake if p == "/proc/cpuinfo" else real(p))
    assert machine.cpu_name() == "Test CPU 9000 @ 1.0GHz"
