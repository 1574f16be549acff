"""The frame pipeline: ordered, bounded, errors named, threads stopped; predict gives the same files pipelined."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
import torch

from helpers import synth_root
from sneroadseg.model import RoadSegPlus
from sneroadseg.model.checkpoint import save_checkpoint
from sneroadseg.workflows.pipeline import OrderedMap, OrderedSink


def _pipeline_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("sneroadseg-")]


def test_ordered_map_keeps_the_order_with_uneven_work() -> None:
    def slow_odd(i: int) -> int:
        time.sleep(0.02 if i % 2 else 0.0)
        return 10 * i

    for prefetch, workers in ((0, 1), (1, 1), (3, 2), (8, 4)):
        with OrderedMap(slow_odd, range(12), prefetch=prefetch, workers=workers) as out:
            assert list(out) == [10 * i for i in range(12)]
    assert not _pipeline_threads()


def test_ordered_map_takes_at_most_prefetch_items_ahead() -> None:
    pulled: list[int] = []

    def items():
        for i in range(50):
            pulled.append(i)
            yield i

    ahead = []
    with OrderedMap(lambda i: i, items(), prefetch=3, workers=2) as out:
        for i in out:
            time.sleep(0.005)  # the feeder has time to run ahead as far as it may
            ahead.append(len(pulled) - (i + 1))
    assert max(ahead) <= 3 and max(ahead) >= 1


def test_an_error_names_the_frame_and_stops_the_threads() -> None:
    def fail_at_5(i: int) -> int:
        if i == 5:
            raise ValueError("bad depth")
        return i

    for prefetch in (0, 2):
        seen = []
        with pytest.raises(ValueError, match="bad depth") as info:
            with OrderedMap(fail_at_5, range(20), prefetch=prefetch, name_of=lambda i: f"um_{i:06d}") as out:
                for i in out:
                    seen.append(i)
        assert seen == [0, 1, 2, 3, 4]
        assert "(while processing frame um_000005)" in info.value.__notes__
        assert not _pipeline_threads()


def test_an_iterator_error_reaches_the_consumer_in_its_turn() -> None:
    def items():
        yield 1
        yield 2
        raise FileNotFoundError("video.mp4: gone")

    got = []
    with pytest.raises(FileNotFoundError, match="video.mp4"):
        with OrderedMap(lambda i: i, items(), prefetch=2) as out:
            got.extend(out)
    assert got == [1, 2]


def test_an_early_exit_and_an_interrupt_stop_the_threads_and_close_the_source() -> None:
    closed = []

    def endless():
        try:
            i = 0
            while True:
                yield i
                i += 1
        finally:
            closed.append(True)

    with OrderedMap(lambda i: i, endless(), prefetch=4, workers=2) as out:
        for i in out:
            if i == 3:
                break
    assert not _pipeline_threads() and closed == [True]
    with pytest.raises(KeyboardInterrupt):
        with OrderedMap(lambda i: i, endless(), prefetch=4) as out:
            for i in out:
                if i == 2:
                    raise KeyboardInterrupt
    assert not _pipeline_threads()


def test_ordered_sink_runs_in_order_and_raises_with_the_name() -> None:
    done: list[int] = []
    with OrderedSink(depth=2) as sink:
        for i in range(10):
            sink.submit(lambda j: (time.sleep(0.002 * (j % 3)), done.append(j)), i, name=str(i))
    assert done == list(range(10))

    def fail(j: int) -> None:
        if j == 3:
            raise OSError("disk full")
        done.append(j)

    for depth in (0, 2):
        done.clear()
        with pytest.raises(OSError, match="disk full") as info:
            with OrderedSink(depth=depth) as sink:
                for i in range(8):
                    sink.submit(fail, i, name=f"frame{i}")
        assert done == [0, 1, 2] and "(while processing frame frame3)" in info.value.__notes__
    assert not _pipeline_threads()


def test_bad_counts_are_refused() -> None:
    with pytest.raises(ValueError, match="prefetch must be a whole number >= 0"):
        OrderedMap(str, [], prefetch=-1)
    with pytest.raises(ValueError, match="workers must be >= 1"):
        OrderedMap(str, [], prefetch=2, workers=0)


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> dict:
    base = tmp_path_factory.mktemp("pipe")
    synth_root(base / "data", 6, 5, (100, 40))
    torch.manual_seed(0)
    save_checkpoint(base / "ck.pt", RoadSegPlus("resnet18", levels=3), extra={"input_size": [96, 32]})
    return {"data": base / "data", "ck": base / "ck.pt"}


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("threshold", ["maxf", 0.5])
def test_predict_pipelined_writes_the_same_files_as_one_frame_at_a_time(small, tmp_path, threshold) -> None:
    from sneroadseg.workflows.predict import predict_dir

    trees = []
    for prefetch, workers in ((0, 1), (2, 1), (4, 3)):
        out = tmp_path / f"p{prefetch}w{workers}"
        written = predict_dir(small["ck"], small["data"], out, levels=2, bev=True, progress=False, engine="torch",
                              overlay_threshold=threshold, prefetch=prefetch, workers=workers)
        assert [p.name for p in written] == sorted(p.name for p in written)  # frame order
        trees.append(_tree(out))
    assert len(trees[0]) == 18  # 6 maps, 6 BEV maps, 6 overlays
    assert trees[1] == trees[0] and trees[2] == trees[0]
    assert not _pipeline_threads()


def test_predict_pipelined_names_a_frame_that_fails(small, tmp_path, monkeypatch) -> None:
    from sneroadseg.workflows import data

    real = data.load_frame

    def broken(frame, *a, **k):
        if frame.name.endswith("3"):
            raise ValueError(f"{frame.depth}: broken on purpose")
        return real(frame, *a, **k)

    monkeypatch.setattr(data, "load_frame", broken)
    from sneroadseg.workflows.predict import predict_dir

    names = sorted(p.stem for p in (small["data"] / "training/image_2").glob("*.png"))
    bad = next(n for n in names if n.endswith("3"))
    with pytest.raises(ValueError, match="broken on purpose") as info:
        predict_dir(small["ck"], small["data"], tmp_path / "o", levels=1, progress=False, engine="torch",
                    overlays=False)
    assert f"(while processing frame {bad})" in info.value.__notes__
    assert not _pipeline_threads()


def test_predict_cli_prefetch_zero_and_default_write_the_same_files(small, tmp_path, capsys) -> None:
    from sneroadseg.cli import main

    args = ["predict", "--checkpoint", str(small["ck"]), "--data", str(small["data"]), "--levels", "1",
            "--engine", "torch", "--quiet", "--out"]
    assert main(args + [str(tmp_path / "serial"), "--prefetch", "0"]) == 0
    assert main(args + [str(tmp_path / "piped")]) == 0
    assert _tree(tmp_path / "serial") == _tree(tmp_path / "piped") and len(_tree(tmp_path / "piped")) == 12
    with pytest.raises(SystemExit):
        main(args + [str(tmp_path / "x"), "--prefetch", "-1"])
    assert "--prefetch: expected a whole number >= 0" in capsys.readouterr().err
