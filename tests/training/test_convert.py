"""``python -m training.convert``: a trusted SB3 zip into our format, beside what is there, never
over it."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest

from tracking_env.config import make_config
from training import convert as convert_module
from training import model_format
from training.convert import convert, main
from training.model_format import load_policy
from training.train import Hyperparameters, make_model, make_vec_env


@pytest.fixture(scope="module")
def sb3_zip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained MaskablePPO saved by SB3 itself (a zip of ours: trusted)."""
    env = make_vec_env([make_config("fig9", duration_s=40.0)], n_copies=1)
    model = make_model("maskable_ppo", env, 3, Hyperparameters(n_steps=32, batch_size=32, n_epochs=1))
    env.close()
    path = tmp_path_factory.mktemp("sb3") / "model.zip"
    model.save(path)
    return path


def listing(directory: Path) -> dict[str, bytes | str]:
    """Every entry of ``directory``: a file's bytes, a link's target."""
    return {p.name: os.readlink(p) if p.is_symlink() else p.read_bytes() for p in sorted(directory.iterdir())}


def test_the_model_lands_beside_the_users_files(sb3_zip: Path, tmp_path: Path) -> None:
    directory = tmp_path / "old_run"
    directory.mkdir()
    (directory / "notes.txt").write_text("the user's")
    figures = convert(sb3_zip, directory)
    assert figures == {"observations": 64, "actions": 5}
    assert sorted(p.name for p in directory.iterdir()) == ["notes.txt", "policy.json", "policy.safetensors"]
    assert (directory / "notes.txt").read_text() == "the user's"
    load_policy(directory)


def test_a_missing_directory_is_created(sb3_zip: Path, tmp_path: Path) -> None:
    convert(sb3_zip, tmp_path / "a" / "model")
    assert sorted(p.name for p in (tmp_path / "a" / "model").iterdir()) == [
        "policy.json",
        "policy.safetensors",
    ]


@pytest.mark.parametrize("taken", ["policy.json", "policy.safetensors"])
@pytest.mark.parametrize("kind", ["file", "dangling link"])
def test_an_entry_of_the_names_it_writes_is_refused_untouched(
    sb3_zip: Path, tmp_path: Path, taken: str, kind: str
) -> None:
    if kind == "file":
        (tmp_path / taken).write_text("the user's")
    else:
        (tmp_path / taken).symlink_to(tmp_path / "nowhere")
    before = listing(tmp_path)
    with pytest.raises(FileExistsError, match=rf"{tmp_path} already holds \['{taken}'\]"):
        convert(sb3_zip, tmp_path)
    assert listing(tmp_path) == before


@pytest.mark.parametrize("appears", ["policy.json", "policy.safetensors"])
def test_a_file_that_appears_during_the_conversion_is_never_overwritten(
    sb3_zip: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, appears: str
) -> None:
    directory = tmp_path / "model"
    directory.mkdir()
    real = model_format.load_trusted_sb3_zip

    def another_writer_meanwhile(path: Any) -> Any:
        (directory / appears).write_text("written by someone else meanwhile")
        return real(path)

    monkeypatch.setattr(model_format, "load_trusted_sb3_zip", another_writer_meanwhile)
    with pytest.raises(FileExistsError, match=rf"{directory / appears} appeared during the conversion"):
        convert(sb3_zip, directory)
    assert listing(directory) == {appears: b"written by someone else meanwhile"}


def test_a_failed_check_keeps_nothing_and_touches_nothing(
    sb3_zip: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "notes.txt").write_text("the user's")
    real, calls = convert_module.action_probabilities, []

    def differs(policy: Any, observations: Any) -> Any:
        """The SB3 policy's probabilities, then the converted one's shifted: a failed check."""
        calls.append(policy)
        return real(policy, observations) + len(calls) - 1

    monkeypatch.setattr(convert_module, "action_probabilities", differs)
    with pytest.raises(ValueError, match=r"differ from .*nothing kept"):
        convert(sb3_zip, tmp_path)
    assert listing(tmp_path) == {"notes.txt": b"the user's"}
    with pytest.raises(ValueError, match="nothing kept"):
        convert(sb3_zip, tmp_path / "new" / "model")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_the_cli_says_one_line_when_the_target_is_taken(
    sb3_zip: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "policy.json").write_text("the user's")
    with pytest.raises(SystemExit) as exit_info:
        main(["--trust", str(sb3_zip), str(tmp_path)])
    assert exit_info.value.code == 2
    assert "already holds ['policy.json']: choose another directory" in capsys.readouterr().err
    assert (tmp_path / "policy.json").read_text() == "the user's"


def test_a_full_disk_says_one_line_and_keeps_nothing(
    sb3_zip: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def full(*args: Any, **kwargs: Any) -> None:
        raise OSError(28, "No space left on device", "policy.safetensors")

    monkeypatch.setattr(model_format, "save_policy", full)
    assert main(["--trust", str(sb3_zip), str(tmp_path / "model")]) == 1
    assert capsys.readouterr().err.splitlines() == [
        "no space left on the device writing policy.safetensors: nothing kept"
    ]
    assert list(tmp_path.iterdir()) == []
