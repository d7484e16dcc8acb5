"""``pbdlab recover`` on finished and foreign files: each record once, the source's profile,
and a refusal that says why."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import DataEnd, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from recorder.errors import NotARecordingError
from recorder.recover import recover

FINISHED = Path(__file__).parent / "data" / "regress" / "raw" / "b3c2_t2.raw.mcap"


def _data_section_schemas(path: Path) -> int:
    """Schema records before the data section ends (the summary repeats them after)."""
    n = 0
    with open(path, "rb") as f:
        for rec in StreamReader(f).records:
            if isinstance(rec, DataEnd):
                break
            n += isinstance(rec, Schema)
    return n


def test_a_finished_recording_is_rewritten_with_each_schema_once(tmp_path: Path) -> None:
    out = tmp_path / "out.mcap"
    report = recover(FINISHED, out)
    with open(FINISHED, "rb") as f:
        src = make_reader(f).get_summary()
    with open(out, "rb") as f:
        reader = make_reader(f)
        got, header = reader.get_summary(), reader.get_header()
    assert src is not None and got is not None
    assert _data_section_schemas(out) == len(src.schemas) == 5  # was 10: summary repeats
    assert len(got.channels) == len(src.channels) and report.channels == len(src.channels)
    assert got.statistics.message_count == src.statistics.message_count == report.messages
    assert header.profile == "pbdlab-raw" and not report.truncated


def test_a_foreign_files_profile_is_kept_not_stamped_pbdlab(tmp_path: Path) -> None:
    src, out = tmp_path / "foreign.mcap", tmp_path / "out.mcap"
    with open(src, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="another tool")
        ch = w.register_channel("/chatter", "json", 0)
        for i in range(3):
            w.add_message(ch, i, b'{"i": %d}' % i, i)
        w.finish()
    report = recover(src, out)
    with open(out, "rb") as f:
        assert make_reader(f).get_header().profile == ""
    assert report.messages == 3


@pytest.mark.parametrize(("content", "why"), [
    (b"", "the file is empty"),
    (b"hello, not a recording\n", "does not start with the MCAP magic"),
    (b"\x89MCA", "does not start with the MCAP magic"),
])
def test_a_file_that_is_not_mcap_is_refused_saying_why(tmp_path: Path, content: bytes,
                                                        why: str) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    with pytest.raises(NotARecordingError) as err:
        recover(bad, tmp_path / "out.mcap")
    line = str(err.value)
    assert str(bad) in line and why in line and "()" not in line and "\n" not in line
