"""The shared command-line rules (rig.cli, rig.files): one-line errors with exit 2, defaults in every option's help,
output paths checked before any work, atomic outputs that honour the umask and leave nothing behind on failure."""
from __future__ import annotations

import os
import stat

import pytest

from rig.cli import (CliError, Parser, check_existing_dir, check_output_dir, check_output_file, integer_at_least,
                     os_error_text)
from rig.files import atomic_output, is_temp_name, new_file_mode


def _parser() -> Parser:
    p = Parser(prog="tool")
    p.add_argument("--count", type=integer_at_least(1), default=3, help="how many")
    p.add_argument("--name", help="a name")
    p.add_argument("--flag", action="store_true", help="a switch")
    p.add_argument("--given", default=5, help="a number (default 5)")
    return p


def test_a_bad_argument_is_one_line_and_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        _parser().parse_args(["--count", "0"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: argument --count: expected a positive integer, got 0")


def test_every_option_says_its_default():
    text = " ".join(_parser().format_help().split())
    assert "how many (default: 3)" in text and "a name (default: not set)" in text
    assert "a switch (default: off)" in text and "a number (default 5)" in text and "(default: 5)" not in text


def test_output_file_checks(tmp_path):
    assert check_output_file(tmp_path / "new" / "deeper" / "r.json", "--report") == tmp_path / "new" / "deeper" / "r.json"
    assert not (tmp_path / "new").exists()                     # checked, not made: a failed run leaves nothing
    with pytest.raises(CliError, match=r"--report .*: is a folder; give a file path"):
        check_output_file(tmp_path, "--report")
    (tmp_path / "file").write_text("x")
    with pytest.raises(CliError, match=r"--report .*r\.json: .*file is a file, not a folder"):
        check_output_file(tmp_path / "file" / "r.json", "--report")
    with pytest.raises(CliError, match=r"must end in \.png or \.pdf"):
        check_output_file(tmp_path / "plot", "--plot", (".png", ".pdf"))


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders (the next test covers root)")
def test_a_read_only_folder_is_refused_before_the_work(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(CliError, match=r"cannot write in .*ro \(permission denied\)"):
            check_output_file(ro / "r.json", "--report")
        with pytest.raises(CliError, match="permission denied"):
            check_output_dir(ro / "out", "--out")
    finally:
        ro.chmod(0o700)


def test_a_folder_the_os_will_not_write_is_refused_with_the_reason_in_words(tmp_path, monkeypatch):
    """The probe's refusal, as the OS gives it to a user without the right (also where the tests run as root)."""
    import tempfile

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied", str(tmp_path / ".tmpab12cd"))

    monkeypatch.setattr(tempfile, "TemporaryFile", refuse)
    with pytest.raises(CliError) as info:
        check_output_file(tmp_path / "r.json", "--report")
    assert str(info.value) == f"--report {tmp_path / 'r.json'}: cannot write in {tmp_path} (permission denied)"
    with pytest.raises(CliError, match=r"cannot write in it \(permission denied\)$"):
        check_output_dir(tmp_path, "--out")


def test_output_and_input_folder_checks(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(CliError, match=r"--out .*file: is a file; give a folder"):
        check_output_dir(tmp_path / "file", "--out")
    assert check_output_dir(tmp_path / "a" / "b", "--out") == tmp_path / "a" / "b"
    with pytest.raises(CliError, match="no such folder"):
        check_existing_dir(tmp_path / "missing", "--checkpoints")
    with pytest.raises(CliError, match="is a file"):
        check_existing_dir(tmp_path / "file", "--checkpoints")


def test_os_errors_read_without_errno_numbers():
    text = os_error_text(PermissionError(13, "Permission denied", "/some/.tmp123"))
    assert text == "permission denied"


def test_atomic_output_replaces_whole_files_with_the_umask_mode_and_cleans_up(tmp_path):
    target = tmp_path / "sub" / "out.txt"
    with atomic_output(target) as tmp:
        assert is_temp_name(tmp.name) and tmp.parent == target.parent
        tmp.write_text("first")
    assert target.read_text() == "first"
    assert stat.S_IMODE(target.stat().st_mode) == new_file_mode()
    with pytest.raises(KeyboardInterrupt):
        with atomic_output(target) as tmp:
            tmp.write_text("half")
            raise KeyboardInterrupt
    assert target.read_text() == "first"                       # the old file stays
    assert sorted(p.name for p in target.parent.iterdir()) == ["out.txt"]   # and no temporary file survives
