"""Every documented example runs as written: README.md and docs/*.md, collected from the files.

What is collected (one test per example, named ``FILE:LINE``):

- every fenced ```` ```python ```` block;
- every command line whose program is ``sneroadseg`` (after optional ``VAR=value``
  environment assignments) in a fenced block (```` ```bash ````, ```` ```sh ```` or
  untagged) or in an indented code block; ``\\`` continuation lines are joined and a
  trailing ``# comment`` is dropped.

Not collected, because they are not ``sneroadseg`` commands: the set-up and test scripts
of the README's quick start and of DEVELOPING.md (``bash scripts/setup.sh``,
``bash scripts/test.sh``: this test runs inside them), ``.venv/bin/python bench/...``
lines, and ``torchrun ... -m sneroadseg train`` in docs/training.md (tests/test_ddp.py
trains two gloo ranks). Blocks fenced as ``text`` hold printed output.

How they run. Each document has a working directory of its own, and its examples run in
the order of the file: an example first runs every example above it in its document (so
``train`` finds the scenes ``synth`` wrote), whichever tests pytest selects. Commands run
in this process through ``sneroadseg.cli.main`` and must exit 0 (a command with
environment assignments runs as ``python -m sneroadseg`` in a subprocess with that
environment). Python blocks are saved as ``example.py`` and run as a script in a
subprocess, as a user would run them (so a missing ``if __name__ == "__main__":`` guard
fails), with a time limit; a ``print(...)  # VALUE`` line whose comment starts with a
literal value (``# 1.0: ...``) must print that value.

The working directory holds what a reader of the pages has at hand:

- ``data/kitti_road``: the shared KITTI road root (``../shared/data``, see
  tests/conftest.py), as a tree of links, so commands may add files to it;
- one frame's files as they lie in a KITTI split folder, at the top: ``image_2/``,
  ``gt_image_2/``, ``calib/``, ``velodyne/`` of the real um_000000, its
  ``depth_u16/um_000000.png`` densified from that scan (what ``sneroadseg depth`` makes)
  and, since the shared data has no right images or disparity maps,
  ``disp_occ/um_000000.png`` (``fx B / z`` of that depth, KITTI's 1/256 px steps) and
  ``image_3/um_000000.png`` (the left image shifted by that disparity);
- ``results/``: a confidence map for every real training frame (its ground truth blurred
  by a 15-pixel box, as docs/kitti.md's table was made);
- ``resnet18-imagenet.pth``: a state dict with torchvision's ResNet-18 names and shapes
  (random values: nothing is downloaded).

An example that uses any of the real files needs the shared data: it skips without it,
and fails under ``CI=true`` (tests/conftest.py).

Markers. Examples that take long run with smaller inputs, marked in the markdown by an
HTML comment (invisible on the rendered page) on the line above a code block::

    <!-- test: --count 100 => --count 8; --epochs 30 => --epochs 1 -->

Each ``OLD => NEW`` replaces ``OLD`` by ``NEW`` in every example of the block before it
runs; every ``OLD`` must occur in the block (a stale marker fails). There is no marker
for skipping: an example that cannot run is rewritten until it can. DEVELOPING.md says
the same.
"""
from __future__ import annotations

import ast
import contextlib
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from helpers import DATA, REPO, require_data

DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
FENCE = re.compile(r"^(`{3,})\s*([\w+-]*)\s*$")
MARKER = re.compile(r"^<!--\s*test:(.*?)-->\s*$")
ENV = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*=")
#: Paths into the real data of the working directory (see the module docstring).
NEEDS_REAL = re.compile(r"data/kitti_road|(?<![\w/.])(image_2|image_3|depth_u16|calib|velodyne|disp_occ|results)/")
#: ``print(...)  # 1.0: ...``: the literal the comment promises.
PROMISE = re.compile(r"^\s*print\((.*)\)\s*#\s*([-+]?[\d.]+(?:e[-+]?\d+)?|True|False|None)(?::|\s|$)")
PYTHON_TIMEOUT_S = 120


@dataclass
class Example:
    doc: str
    line: int
    kind: str                      # "python" or "command"
    text: str                      # as written in the file
    subs: list = field(default_factory=list)
    problem: str = ""              # a marker that does not fit its block

    @property
    def id(self) -> str:
        return f"{self.doc}:{self.line}"

    def code(self) -> str:
        text = self.text
        for old, new in self.subs:
            text = text.replace(old, new)
        return text


def _parse_marker(body: str, where: str) -> list[tuple[str, str]]:
    subs = []
    for part in filter(None, (p.strip() for p in body.split(";"))):
        if "=>" not in part:
            raise ValueError(f"{where}: test marker part {part!r} is not 'OLD => NEW'")
        old, new = (s.strip() for s in part.split("=>", 1))
        subs.append((old, new))
    return subs


def _commands(lines: list[str], first: int) -> list[tuple[int, str]]:
    """(line number, command) of the ``sneroadseg`` command lines among ``lines``."""
    out, i = [], 0
    while i < len(lines):
        start, text = first + i, lines[i].strip()
        while text.endswith("\\") and i + 1 < len(lines):
            i += 1
            text = text[:-1].rstrip() + " " + lines[i].strip()
        i += 1
        try:
            words = shlex.split(text, comments=True)
        except ValueError:
            continue
        while words and ENV.match(words[0]):
            words.pop(0)
        if words and words[0] == "sneroadseg":
            out.append((start, text))
    return out


def collect(path: Path) -> list[Example]:
    """The examples of one markdown file (see the module docstring)."""
    doc = path.relative_to(REPO).as_posix()
    lines = path.read_text().splitlines()
    out: list[Example] = []
    subs: list = []
    i = 0
    while i < len(lines):
        line = lines[i]
        m = MARKER.match(line.strip())
        fence = FENCE.match(line)
        if m:
            subs = _parse_marker(m.group(1), f"{doc}:{i + 1}")
            i += 1
            continue
        block: list[Example] = []
        if fence:
            end = i + 1
            while end < len(lines) and not lines[end].startswith(fence.group(1)):
                end += 1
            body, lang = lines[i + 1:end], fence.group(2).lower()
            if lang == "python":
                block = [Example(doc, i + 1, "python", "\n".join(body) + "\n")]
            elif lang in ("", "bash", "sh", "shell", "console"):
                block = [Example(doc, n, "command", t) for n, t in _commands(body, i + 2)]
            i = end + 1
        elif line.startswith("    ") and (i == 0 or not lines[i - 1].strip() or MARKER.match(lines[i - 1].strip())):
            end = i
            while end < len(lines) and (lines[end].startswith("    ") or not lines[end].strip()):
                end += 1
            block = [Example(doc, n, "command", t) for n, t in _commands(lines[i:end], i + 1)]
            i = end
        else:
            if line.strip() and subs:
                raise ValueError(f"{doc}:{i}: a test marker must stand right above a code block")
            i += 1
            continue
        for old, _ in subs:
            if not any(old in ex.text for ex in block):
                for ex in block:
                    ex.problem = f"the test marker above this block replaces {old!r}, which it does not hold"
        for ex in block:
            ex.subs = list(subs)
        out.extend(block)
        subs = []
    return out


EXAMPLES = [ex for path in DOCS for ex in collect(path)]


def test_collects_every_example_kind():
    """The collector finds what the pages hold: python blocks and commands of every page that has them."""
    by_doc = {}
    for ex in EXAMPLES:
        by_doc.setdefault(ex.doc, set()).add(ex.kind)
    assert by_doc["README.md"] == {"python", "command"}
    for doc in ("docs/kitti.md", "docs/synth.md", "docs/depth.md", "docs/training.md", "docs/normals.md",
                "docs/model.md"):
        assert by_doc[doc] == {"python", "command"}, doc
    # every line of a code block that starts with "sneroadseg " is an example
    for path in DOCS:
        doc = path.relative_to(REPO).as_posix()
        found = {ex.line for ex in EXAMPLES if ex.doc == doc and ex.kind == "command"}
        in_code, previous = False, ""
        for n, line in enumerate(path.read_text().splitlines(), start=1):
            if FENCE.match(line):
                in_code = not in_code
            continued = previous.rstrip().endswith("\\")   # part of the command above
            if re.match(r"^\s*sneroadseg ", line) and (in_code or line.startswith("    ")) and not continued:
                assert n in found, f"{doc}:{n} is not collected"
            previous = line


def test_collector_reads_markers(tmp_path):
    md = tmp_path / "x.md"
    md.write_text("text\n\n<!-- test: --count 100 => --count 2 -->\n```bash\nsneroadseg synth --out o \\\n"
                  "    --count 100   # many\nbash scripts/test.sh\n```\n\n    sneroadseg demo --quick\n\n"
                  "<!-- test: 375 => 64 -->\n```python\nprint(1)\n```\n")
    old = globals()["REPO"]
    try:
        globals()["REPO"] = tmp_path
        got = collect(md)
    finally:
        globals()["REPO"] = old
    assert [(e.line, e.kind) for e in got] == [(5, "command"), (10, "command"), (13, "python")]
    assert got[0].code() == "sneroadseg synth --out o --count 2   # many" and not got[0].problem
    assert got[1].subs == [] and "375" in got[2].problem


# --------------------------------------------------------------------------- the working directory


def _link_tree(src: Path, dst: Path) -> None:
    """``dst``: real folders, every file a link to its twin under ``src``."""
    for d, _, files in os.walk(src):
        rel = Path(d).relative_to(src)
        (dst / rel).mkdir(parents=True, exist_ok=True)
        for f in files:
            os.symlink(Path(d, f).resolve(), dst / rel / f)


def _imagenet_like_weights(path: Path) -> None:
    import torch

    from sneroadseg.model.encoders import build_encoder

    state = build_encoder("resnet18").state_dict()
    state["fc.weight"], state["fc.bias"] = torch.zeros(1000, 512), torch.zeros(1000)  # torchvision has a classifier
    torch.save(state, path)


def _real_frame_files(root: Path, kitti: Path) -> None:
    """um_000000's files at the top of ``root``, as in a KITTI split folder (module docstring)."""
    import cv2

    from sneroadseg import io as sio
    from sneroadseg.calib import Calibration
    from sneroadseg.depth import depth_from_velodyne

    src = kitti / "training"
    for sub, name in (("image_2", "um_000000.png"), ("gt_image_2", "um_road_000000.png"),
                      ("calib", "um_000000.txt"), ("velodyne", "um_000000.bin")):
        (root / sub).mkdir()
        os.symlink((src / sub / name).resolve(), root / sub / name)
    left = sio.read_rgb(src / "image_2" / "um_000000.png")
    z = depth_from_velodyne(src / "velodyne" / "um_000000.bin", src / "calib" / "um_000000.txt", left.shape[:2])
    z = np.where(z <= 65.535, z, 0.0)
    sio.write_depth_u16(root / "depth_u16" / "um_000000.png", z)
    fx, baseline = Calibration.from_file(src / "calib" / "um_000000.txt").baseline
    disp = np.where(z > 0, fx * baseline / np.where(z > 0, z, 1.0), 0.0)
    sio.write_png(root / "disp_occ" / "um_000000.png", np.clip(np.rint(disp * 256), 0, 65535).astype(np.uint16))
    h, w = z.shape
    xs = np.arange(w, dtype=np.float32)[None].repeat(h, 0)
    # The right camera sees a left pixel at x - d: sample the left image at x + d of the right pixel
    # (the disparity of the nearest valid left pixel of the same row, 0 where none).
    filled = disp.astype(np.float32)
    for r in range(h):
        row = filled[r]
        ok = row > 0
        if ok.any():
            filled[r] = np.interp(np.arange(w), np.flatnonzero(ok), row[ok])
    right = cv2.remap(left, xs + filled, np.arange(h, dtype=np.float32)[:, None].repeat(w, 1),
                      cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    sio.write_png(root / "image_3" / "um_000000.png", right)


def _blurred_results(out: Path, kitti: Path) -> None:
    import cv2

    from sneroadseg import io as sio
    from sneroadseg.kitti import KittiRoad, read_gt

    for f in KittiRoad(kitti, "training").frames:
        road, _ = read_gt(f.gt)
        conf = cv2.blur(np.asarray(road, np.float32) * 255, (15, 15))
        sio.write_png(out / f"{f.gt_name}.png", np.clip(np.rint(conf), 0, 255).astype(np.uint8))


@pytest.fixture(scope="session")
def docs_base(tmp_path_factory) -> Path:
    """What every document's working directory starts from (module docstring)."""
    base = tmp_path_factory.mktemp("docs_base")
    _imagenet_like_weights(base / "resnet18-imagenet.pth")
    kitti = DATA / "kitti_road"
    if kitti.is_dir():
        _link_tree(kitti, base / "data" / "kitti_road")
        _real_frame_files(base, kitti)
        _blurred_results(base / "results", kitti)
    return base


class DocRun:
    """One document's working directory and the outcome of its examples, run in file order."""

    def __init__(self, doc: str, base: Path, work: Path) -> None:
        self.examples = [ex for ex in EXAMPLES if ex.doc == doc]
        self.work = work
        shutil.copytree(base, work, symlinks=True)
        self.outcome: dict[int, str | None] = {}  # index -> None (passed) or the failure

    def result(self, ex: Example) -> tuple[str | None, list[str]]:
        """(this example's failure or None, the earlier examples of the document that failed)."""
        k = self.examples.index(ex)
        for i in range(k + 1):
            if i not in self.outcome:
                self.outcome[i] = self._run(self.examples[i])
        return self.outcome[k], [self.examples[i].id for i in range(k) if self.outcome[i] is not None]

    def _run(self, ex: Example) -> str | None:
        if ex.problem:
            return ex.problem
        if NEEDS_REAL.search(ex.code()) and not (self.work / "data" / "kitti_road").is_dir():
            return "needs the shared data"
        return run_python(ex, self.work) if ex.kind == "python" else run_command(ex, self.work)


def _env() -> dict:
    import sneroadseg

    package_parent = str(Path(sneroadseg.__file__).resolve().parents[1])
    return {**os.environ, "PYTHONPATH": os.pathsep.join([package_parent, os.environ.get("PYTHONPATH", "")])}


def run_python(ex: Example, work: Path) -> str | None:
    code = ex.code()
    script = work / "example.py"
    script.write_text(code)
    try:
        proc = subprocess.run([sys.executable, script.name], cwd=work, env=_env(), capture_output=True,
                              text=True, timeout=PYTHON_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return f"did not finish in {PYTHON_TIMEOUT_S} s"
    if proc.returncode != 0:
        return f"exit status {proc.returncode}:\n{proc.stderr[-3000:]}"
    printed = [s.strip() for s in proc.stdout.splitlines()]
    for line in code.splitlines():
        m = PROMISE.match(line)
        if m and repr(ast.literal_eval(m.group(2))) not in printed:
            return f"{line.strip()!r} promises {m.group(2)}, but the example printed {printed}"
    return None


def run_command(ex: Example, work: Path) -> str | None:
    words = shlex.split(ex.code(), comments=True)
    env = {}
    while ENV.match(words[0]):
        key, value = words.pop(0).split("=", 1)
        env[key] = value
    args = words[1:]
    if env:
        proc = subprocess.run([sys.executable, "-m", "sneroadseg", *args], cwd=work, env={**_env(), **env},
                              capture_output=True, text=True, timeout=300)
        return None if proc.returncode == 0 else f"exit status {proc.returncode}:\n{proc.stderr[-3000:]}"
    import torch

    from sneroadseg.cli import main

    threads, out, err = torch.get_num_threads(), io.StringIO(), io.StringIO()
    old = Path.cwd()
    try:
        os.chdir(work)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                status = main(args)
            except SystemExit as exc:  # argparse
                status = exc.code if isinstance(exc.code, int) else 2
    finally:
        os.chdir(old)
        torch.set_num_threads(threads)
    return None if status == 0 else f"exit status {status}:\n{err.getvalue()[-3000:]}{out.getvalue()[-1000:]}"


_RUNS: dict[str, DocRun] = {}


@pytest.mark.parametrize("ex", EXAMPLES, ids=[ex.id for ex in EXAMPLES])
def test_documented_example_runs(ex: Example, docs_base: Path, tmp_path_factory) -> None:
    if NEEDS_REAL.search(ex.code()):
        require_data(DATA / "kitti_road")
    if ex.doc not in _RUNS:
        _RUNS[ex.doc] = DocRun(ex.doc, docs_base, tmp_path_factory.mktemp("docs") / Path(ex.doc).stem)
    failure, earlier = _RUNS[ex.doc].result(ex)
    if failure is not None:
        note = f" (earlier examples of {ex.doc} that failed: {', '.join(earlier)})" if earlier else ""
        pytest.fail(f"{ex.id}: {ex.code().strip()[:300]}\n{failure}{note}", pytrace=False)


def test_synth_example_without_its_main_guard_fails_fast_with_one_line(tmp_path) -> None:
    """docs/synth.md's quick start saved as a script without the guard: each spawned worker imports
    the script again; write_dataset stops with one line naming the cause, within seconds, instead
    of a pool restarting the dying workers for ever."""
    import textwrap
    import time

    ex = next(e for e in EXAMPLES if e.doc == "docs/synth.md" and e.kind == "python")
    head, body = ex.code().split('if __name__ == "__main__":', 1)
    body = body.split("\n", 1)[1]
    script = tmp_path / "noguard.py"
    script.write_text(head + textwrap.dedent(body).replace("(1242, 375)", "(208, 64)"))
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, script.name], cwd=tmp_path, env=_env(), capture_output=True,
                          text=True, timeout=60)
    elapsed = time.perf_counter() - t0
    assert proc.returncode == 1
    assert proc.stderr.count("Traceback") == 1, proc.stderr    # the parent's error alone, no worker's
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("RuntimeError: write_dataset(workers=2): the worker processes died as they started")
    assert 'if __name__ == "__main__":' in last
    assert elapsed < 10, elapsed
    assert not (tmp_path / "out" / "training").exists()
