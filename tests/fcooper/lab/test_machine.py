"""fcooper.lab.machine: what a result records about the host it was measured on."""

from __future__ import annotations

import math

import torch

from fcooper.lab.machine import host_line, machine_info


def test_machine_info_records_the_hosts_speed_and_leaves_the_threads_alone() -> None:
    threads, rng = torch.get_num_threads(), torch.get_rng_state()
    info = machine_info()
    assert torch.get_num_threads() == threads  # the calibration ran on one thread and restored
    assert torch.equal(torch.get_rng_state(), rng)  # and drew nothing from the global RNG
    speed = info["conv_gflops"]
    assert isinstance(speed, float) and math.isfinite(speed) and 0.1 < speed < 1e4
    line = host_line(info)
    assert line.startswith(f"Machine: {info['cpu']}, {info['cores']} cores (one thread: ")
    assert f"{speed:g} GFLOP/s on a 3x3 conv), torch {info['torch']}" in line
    old = {k: v for k, v in info.items() if k != "conv_gflops"}  # results written before it
    assert host_line(old) == f"Machine: {info['cpu']}, {info['cores']} cores, torch {info['torch']}"
