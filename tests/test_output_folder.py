"""An output folder appears whole or not at all, and ufmd replaces only what it wrote itself."""

from __future__ import annotations

import pytest

from ufmd.output_folder import OutputError, staged


def test_an_earlier_output_is_replaced_whole_and_nothing_is_left_beside_it(tmp_path):
    out = tmp_path / "ident"
    out.mkdir()
    (out / "summary.md").write_text("old\n")
    (out / "fpa_fit.png").write_bytes(b"old")
    with staged(out) as folder:
        (folder / "summary.md").write_text("new\n")
        assert not (out / "summary.md").read_text() == "new\n"  # nothing shows before the end
    assert sorted(p.name for p in out.iterdir()) == ["summary.md"] and (out / "summary.md").read_text() == "new\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ident"]


@pytest.mark.parametrize("error", [KeyboardInterrupt, RuntimeError])
def test_an_interrupt_or_an_error_leaves_the_folder_as_it_was(tmp_path, error):
    out = tmp_path / "tune"
    out.mkdir()
    (out / "gains.toml").write_text("[gains]\n")
    with pytest.raises(error):
        with staged(out) as folder:
            (folder / "gains.toml").write_text("half")
            raise error()
    assert (out / "gains.toml").read_text() == "[gains]\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tune"]


def test_a_folder_holding_other_files_is_refused_never_deleted(tmp_path):
    (tmp_path / "notes.txt").write_text("mine\n")
    with pytest.raises(OutputError, match=r"holds files ufmd did not write \(notes\.txt\)"):
        with staged(tmp_path):
            pass
    assert (tmp_path / "notes.txt").read_text() == "mine\n"
