"""``lxl-export``'s last step, :func:`lxl.deploy.cli._place`: the checked graph takes the name ``--out`` and never
replaces a file there, with hard links and, where a file system has none, through an exclusive claim; and the
``--out`` checks that run before any model is loaded."""

import errno
import os

import pytest

from lxl.deploy import cli
from lxl.deploy.cli import _place


def _checked(tmp_path, data=b"graph"):
    f = tmp_path / ".m.onnx.unchecked-1"
    f.write_bytes(data)
    return f


def _no_hard_links(code):
    def link(src, dst):
        raise OSError(code, os.strerror(code))
    return link


def test_a_hard_link_gives_out_the_checked_bytes(tmp_path):
    src, out = _checked(tmp_path), tmp_path / "m.onnx"
    _place(src, out)
    assert out.read_bytes() == b"graph"


@pytest.mark.parametrize("code", [errno.EPERM, errno.EOPNOTSUPP])
def test_without_hard_links_the_checked_file_is_renamed_onto_a_claimed_name(tmp_path, monkeypatch, code):
    monkeypatch.setattr(cli.os, "link", _no_hard_links(code))
    src, out = _checked(tmp_path), tmp_path / "m.onnx"
    _place(src, out)
    assert out.read_bytes() == b"graph" and not src.exists()


@pytest.mark.parametrize("fallback", [False, True])
def test_an_existing_out_is_never_replaced(tmp_path, monkeypatch, fallback):
    if fallback:
        monkeypatch.setattr(cli.os, "link", _no_hard_links(errno.EPERM))
    src, out = _checked(tmp_path), tmp_path / "m.onnx"
    out.write_bytes(b"the user's file")
    with pytest.raises(FileExistsError):
        _place(src, out)
    assert out.read_bytes() == b"the user's file" and src.read_bytes() == b"graph"


def test_a_link_that_fails_for_another_reason_is_not_papered_over_by_a_rename(tmp_path, monkeypatch):
    monkeypatch.setattr(cli.os, "link", _no_hard_links(errno.EIO))
    src, out = _checked(tmp_path), tmp_path / "m.onnx"
    with pytest.raises(OSError) as e:
        _place(src, out)
    assert e.value.errno == errno.EIO and not out.exists()


def test_a_failed_rename_releases_the_claim(tmp_path, monkeypatch):
    monkeypatch.setattr(cli.os, "link", _no_hard_links(errno.EPERM))

    def replace(src, dst):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(cli.os, "replace", replace)
    src, out = _checked(tmp_path), tmp_path / "m.onnx"
    with pytest.raises(OSError):
        _place(src, out)
    assert not out.exists() and src.exists()


def test_out_in_a_missing_folder_is_refused_in_one_line_before_anything_is_made(tmp_path, capsys):
    out = tmp_path / "new" / "m.onnx"
    assert cli.main([str(tmp_path / "best.pt"), "--out", str(out)]) == 2
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert len(err) == 1 and "--out" in err[0] and "existing folder" in err[0] and str(out) in err[0]
    assert not (tmp_path / "new").exists()
