"""The README's Python examples run as written (with the KITTI root pointed at the shared data)."""
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def test_readme_has_examples():
    assert len(_blocks()) == 3


@pytest.mark.parametrize("index", range(3))
def test_readme_example_runs(index, kitti_root):
    code = _blocks()[index].replace('"data/kitti_road"', repr(str(kitti_root)))
    # Same code at a smaller size: the example's point is the API, not the timing.
    code = code.replace("1, 3, 384, 1248", "1, 3, 128, 416")
    exec(compile(code, f"README.md block {index}", "exec"), {})
