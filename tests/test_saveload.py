"""
Saving and loading beyond SB3's own tests: atomic saves, the safe load that unpickles nothing, and loads that refuse
files no run can produce.
"""

from __future__ import annotations

import errno
import io
import os
import stat
import zipfile

import pytest
import stable_baselines3.common.save_util as sb3_save_util
from conftest import assert_same_tables, snapshot, tiny_env

from sb3_tripleqa import TripleQA


def _trained(steps=300, seed=0, **kwargs):
    model = TripleQA("TabularPolicy", tiny_env(), seed=seed, **kwargs)
    model.learn(steps)
    return model


# ============================================================================ atomic save (D4)


def _failing_th_save(error):
    """A ``th.save`` that writes part of its payload, then fails (a full disk, or Ctrl-C)."""

    def th_save(obj, file, *args, **kwargs):
        file.write(b"\0" * 4096)
        raise error

    return th_save


@pytest.mark.parametrize("error", [OSError(errno.ENOSPC, "No space left on device"), KeyboardInterrupt()],
                         ids=["ENOSPC", "KeyboardInterrupt"])  # fmt: skip
def test_a_failed_save_leaves_the_previous_file_intact(tmp_path, monkeypatch, error):
    path = tmp_path / "model.zip"
    good = _trained(300)
    good.save(path)
    saved = path.read_bytes()
    better = _trained(600)
    monkeypatch.setattr(sb3_save_util.th, "save", _failing_th_save(error))
    with pytest.raises(type(error)):
        better.save(path)
    monkeypatch.undo()
    assert path.read_bytes() == saved
    assert sorted(os.listdir(tmp_path)) == ["model.zip"]  # no temporary file left behind
    assert_same_tables(snapshot(TripleQA.load(path)), snapshot(good))


def test_a_failed_write_of_the_data_leaves_the_previous_file_intact(tmp_path, monkeypatch):
    path = tmp_path / "model"
    _trained(300).save(path)
    saved = (tmp_path / "model.zip").read_bytes()
    real_writestr = zipfile.ZipFile.writestr

    def writestr(self, name, data, *args, **kwargs):
        if name == "data":
            real_writestr(self, name, data[: len(data) // 2], *args, **kwargs)
            raise KeyboardInterrupt
        return real_writestr(self, name, data, *args, **kwargs)

    monkeypatch.setattr(zipfile.ZipFile, "writestr", writestr)
    with pytest.raises(KeyboardInterrupt):
        _trained(500).save(path)
    monkeypatch.undo()
    assert (tmp_path / "model.zip").read_bytes() == saved
    assert os.listdir(tmp_path) == ["model.zip"]
    TripleQA.load(path)


def test_save_resolves_paths_as_sb3_and_keeps_permissions(tmp_path):
    model = _trained(200)
    model.save(tmp_path / "plain")  # no suffix: .zip added
    assert (tmp_path / "plain.zip").is_file()
    os.chmod(tmp_path / "plain.zip", 0o640)
    model.save(tmp_path / "plain.zip")
    assert stat.S_IMODE(os.stat(tmp_path / "plain.zip").st_mode) == 0o640
    (tmp_path / "folder.zip").mkdir()
    with pytest.warns(UserWarning, match="is a folder"):
        model.save(tmp_path / "folder.zip")
    assert (tmp_path / "folder.zip_2").is_file()
    with pytest.warns(UserWarning, match="does not exist"):
        model.save(tmp_path / "new" / "dir" / "m.zip")
    assert (tmp_path / "new" / "dir" / "m.zip").is_file()
    os.symlink(tmp_path / "plain.zip", tmp_path / "link.zip")
    _trained(400).save(tmp_path / "link.zip")  # the link's target is replaced, the link stays
    assert os.path.islink(tmp_path / "link.zip")
    assert TripleQA.load(tmp_path / "plain.zip").num_timesteps == 400
    buffer = io.BytesIO()
    model.save(buffer)  # a file object is written in place, as SB3 does
    buffer.seek(0)
    assert_same_tables(snapshot(TripleQA.load(buffer)), snapshot(model))


def test_a_path_that_cannot_be_written_gets_an_os_error_naming_it():
    with pytest.raises(OSError, match="Cannot save the model.*/proc/x.zip"):
        _trained(100).save("/proc/x.zip")
