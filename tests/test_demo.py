"""The demo in --quick mode: every report file appears and the summary names every level."""
from __future__ import annotations

from pathlib import Path

from sneroadseg.cli import main


def test_quick_demo_writes_the_report(tmp_path: Path, capsys) -> None:
    out = tmp_path / "report"
    assert main(["demo", "--quick", "--out", str(out), "--quiet", "--threads", "2"]) == 0
    for name in ("report.md", "normals.png", "overlays.png", "pr_curves.png", "levels.png",
                 "model/best.pt", "model/last.pt", "model/log.csv", "model/curves.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    report = (out / "report.md").read_text()
    rows = [line for line in report.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert [r.split("|")[1].strip() for r in rows] == ["1", "2", "3", "4"]  # the demo trains 4 levels
    summary = capsys.readouterr().out
    assert "level 3 validation MaxF" in summary and "report.md" in summary
    assert len(list((out / "data/train/training/image_2").glob("*.png"))) == 4
