"""Proprio log files: write → read round trip, bad records skipped and counted, cut tails tolerated."""

from __future__ import annotations

from pathlib import Path

import msgpack
import numpy as np
import pytest

from agent.errors import ProprioLogError
from agent.kinematics import RobotModel
from agent.proprio_log import LogStats, ProprioLogWriter, read_frames, write_log
from agent.synthetic import TrotSpec, trot_frames
from schemas import codec
from schemas.messages import ProprioFrames


@pytest.fixture(scope="module")
def frames() -> list[ProprioFrames]:
    return trot_frames(RobotModel.load("laikago"), TrotSpec(duration_s=1.0, mission="m-log", agent="a-log"))


def same(a: ProprioFrames, b: ProprioFrames) -> bool:
    return codec.encode(a) == codec.encode(b)


def test_round_trip(tmp_path: Path, frames: list[ProprioFrames]) -> None:
    path = tmp_path / "run.proprio"
    assert write_log(path, frames) == len(frames) == 10
    stats = LogStats()
    back = list(read_frames(path, stats))
    assert len(back) == len(frames)
    assert all(same(a, b) for a, b in zip(frames, back, strict=True))
    assert np.array_equal(back[3].q, frames[3].q)
    assert stats.records == 10 and stats.rejects == {} and stats.truncated_bytes == 0
    # the file is the plain concatenation of the codec's messages (any msgpack reader can stream it)
    assert path.read_bytes() == b"".join(codec.encode(f) for f in frames)


def test_append(tmp_path: Path, frames: list[ProprioFrames]) -> None:
    path = tmp_path / "run.proprio"
    with ProprioLogWriter(path) as w:
        w.write(frames[0])
    with ProprioLogWriter(path, append=True) as w:
        w.write(frames[1])
    assert [f.t[0] for f in read_frames(path)] == [frames[0].t[0], frames[1].t[0]]


def test_bad_records_are_skipped_and_counted(tmp_path: Path, frames: list[ProprioFrames]) -> None:
    body = msgpack.unpackb(codec.encode(frames[1]), raw=False)
    body["q"] = body["q"][:-8]  # one float short: wrong shape
    path = tmp_path / "bad.proprio"
    path.write_bytes(
        codec.encode(frames[0])
        + msgpack.packb(body, use_bin_type=True)
        + msgpack.packb({"v": 1, "kind": "nonsense"})
        + msgpack.packb([1, 2, 3])
        + codec.encode(frames[2])
    )
    stats = LogStats()
    back = list(read_frames(path, stats))
    assert [b.t[0] for b in back] == [frames[0].t[0], frames[2].t[0]]
    assert stats.records == 2
    assert stats.rejects == {"invalid": 1, "kind": 1, "undecodable": 1}


def test_cut_tail_ends_the_stream(tmp_path: Path, frames: list[ProprioFrames]) -> None:
    whole = codec.encode(frames[0]) + codec.encode(frames[1])
    path = tmp_path / "cut.proprio"
    path.write_bytes(whole[:-100])
    stats = LogStats()
    assert len(list(read_frames(path, stats))) == 1
    assert stats.truncated_bytes == len(codec.encode(frames[1])) - 100


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ProprioLogError, match="cannot open"):
        list(read_frames(tmp_path / "nope.proprio"))


def test_corrupt_bytes_end_the_readable_part(tmp_path: Path, frames: list[ProprioFrames]) -> None:
    first, second = codec.encode(frames[0]), codec.encode(frames[1])
    path = tmp_path / "corrupt.proprio"
    path.write_bytes(first + b"\xc1" + second)  # 0xc1 is never used by msgpack: no framing to resync on
    stats = LogStats()
    assert [f.t[0] for f in read_frames(path, stats)] == [frames[0].t[0]]
    assert stats.rejects == {"undecodable": 1}
    assert stats.truncated_bytes == 1 + len(second)
