"""The environment variables multinav reads are checked as its flags are (multinav.environment): one line naming the
variable, exit 2, nothing written; a relative path is made absolute against the working directory."""

import os
from pathlib import Path

import pytest
from test_deep_runs import write_experiment

from multinav.__main__ import main
from multinav.environment import check_environment, compiler

ROOT = Path(__file__).resolve().parent.parent

TABULAR = ["train", "--params", str(ROOT / "experiments/fig2a/rooms4-q.yaml"),
           "--set", "levels.grid.algorithm.total_steps=2000"]


@pytest.mark.parametrize("name, value, message", [
    ("MULTINAV_RAY_TEMP", "", "must not be empty (a path; unset it for the default /tmp/multinav-ray-<uid>)"),
    ("MULTINAV_RAY_TEMP", "afile", "{cwd}/afile exists and is not a directory"),
    ("MULTINAV_CACHE", "", "must not be empty (a path; unset it for the default ~/.cache/multinav)"),
    ("MULTINAV_CACHE", "afile/cache", "cannot create {cwd}/afile/cache: {cwd}/afile is not a directory"),
    ("MULTINAV_PER_STATE", "cpp", "expected torch (torch's ops) or unset (the C++ kernels), got 'cpp'"),
    ("CXX", "no-such-compiler", "'no-such-compiler' is not a program on PATH (it is run as one program, without "
     "arguments)"),
    ("MULTINAV_KERNEL_TARGET", "bogus", "{cxx} refuses -march=bogus (e.g. x86-64, x86-64-v2, x86-64-v3, x86-64-v4, "
     "native)"),
])
def test_a_bad_variable_is_one_line_naming_it(tmp_path, monkeypatch, capsys, name, value, message):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("CXX", raising=False)
    Path("afile").write_text("")
    monkeypatch.setenv(name, value)
    assert main(TABULAR) == 2
    cxx = Path(compiler() or "").name
    assert capsys.readouterr().err == f"error: {name}: {message.format(cwd=tmp_path, cxx=cxx)}\n"
    assert [p.name for p in tmp_path.iterdir()] == ["afile"]


def test_a_relative_path_is_made_absolute_against_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MULTINAV_RAY_TEMP", "ray")
    monkeypatch.setenv("MULTINAV_CACHE", "cache")
    check_environment()
    assert os.environ["MULTINAV_RAY_TEMP"] == str(tmp_path / "ray")
    assert os.environ["MULTINAV_CACHE"] == str(tmp_path / "cache")
    assert list(tmp_path.iterdir()) == []


def test_a_ray_root_too_long_for_its_sockets_is_one_line_before_anything_is_written(tmp_path, monkeypatch, capsys):
    """A relative root under a deep working directory was Ray's traceback (temp_dir must be absolute), then its
    socket paths too long, with an empty session directory left."""
    monkeypatch.chdir(tmp_path)
    params = write_experiment(Path("."), out="out")
    monkeypatch.setenv("MULTINAV_RAY_TEMP", "ray" + "-" * 40)
    assert main(["train", "--params", str(params)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: MULTINAV_RAY_TEMP: {tmp_path}/ray{'-' * 40} is too long by ") and \
        err.endswith(" must fit in 107 bytes\n") and err.count("\n") == 1
    assert [p.name for p in tmp_path.iterdir()] == ["corridor.yaml"]
