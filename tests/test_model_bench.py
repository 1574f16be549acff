"""bench/roadseg_levels.py still runs (a tiny size, one round): the benchmark cannot rot silently."""
from __future__ import annotations

import pytest

from helpers import load_bench

torch = pytest.importorskip("torch")
torch.set_num_threads(1)


def test_level_benchmark_prints_a_row_per_level(tmp_path, capsys):
    bench = load_bench("roadseg_levels")
    plot = tmp_path / "levels.png"
    assert bench.main(["--sizes", "40x32", "--warmup", "0", "--repeats", "1", "--threads", "1",
                       "--levels", "1,3,5", "--plot", str(plot)]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| ") and line[2].isdigit()]
    levels_table, engines_table = rows[:3], rows[3:]
    assert [r.split("|")[1].strip() for r in levels_table] == ["1", "3", "5"]
    assert levels_table[-1].split("|")[2].strip() == "28.41"  # ResNet-18 RoadSeg+, all levels: 28.41 M parameters
    # the engine table: a row per level, ms and the ratio to PyTorch eager for each default engine
    head = next(line for line in out.splitlines() if line.startswith("| L | torch ms"))
    assert "torch-cl" in head and "| ort |" in head and "ort-int8" in head
    assert [r.split("|")[1].strip() for r in engines_table] == ["1", "3", "5"]
    assert all(len(r.split("|")) == len(head.split("|")) for r in engines_table)
    assert "40x32" in out  # not a multiple of 32: timed through predict(pad=True)
    assert plot.is_file()
