"""`latentnn collect` never replaces an existing demo file unless told to."""

from __future__ import annotations

import pytest

from latentnn.cli import main
from latentnn.demos.io import check_writable, load_demos
from latentnn.errors import LatentnnError

OLD = b"an earlier session's demos\x00\x01"


def collect_args(out) -> list[str]:
    return [
        "collect",
        "--task",
        "fake",
        "--num-demos",
        "1",
        "--image-size",
        "32",
        "--out",
        str(out),
    ]


def test_existing_file_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    out = tmp_path / "demos.hdf5"
    out.write_bytes(OLD)

    def no_work(*args, **kwargs):
        raise AssertionError("collect_demos ran although the output exists")

    monkeypatch.setattr("latentnn.demos.collect.collect_demos", no_work)
    assert main(collect_args(out)) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("latentnn: error:")
    assert str(out) in err[0] and "--overwrite" in err[0]
    assert out.read_bytes() == OLD
    # no temporary file was left next to it either
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos.hdf5"]


def test_overwrite_replaces_the_file(tmp_path, capsys):
    out = tmp_path / "demos.hdf5"
    out.write_bytes(OLD)
    assert main([*collect_args(out), "--overwrite"]) == 0
    assert out.read_bytes() != OLD
    episodes, meta = load_demos(out, image_size=32, task="fake")
    assert meta["num_demos"] == 1 and episodes[0].success
    assert "kept 1 demos" in capsys.readouterr().out


def test_new_file_needs_no_flag(tmp_path):
    out = tmp_path / "sub" / "demos.hdf5"
    assert main(collect_args(out)) == 0
    assert load_demos(out)[1]["num_demos"] == 1


def test_check_writable_messages(tmp_path):
    check_writable(tmp_path / "new.hdf5", overwrite=False)
    (tmp_path / "old.hdf5").write_bytes(OLD)
    check_writable(tmp_path / "old.hdf5", overwrite=True)
    with pytest.raises(LatentnnError, match=r"old\.hdf5 already exists: pass --overwrite"):
        check_writable(tmp_path / "old.hdf5", overwrite=False)
    with pytest.raises(LatentnnError, match="is a folder"):
        check_writable(tmp_path, overwrite=True)
