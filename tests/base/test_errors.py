"""The one input-error type and the command-line guard (issue 14): every boundary's error
is an InputError, the guard prints it as one line with exit code 2, and a bug keeps its
traceback."""

import pytest

from data_tools.database import ClipError
from experiments.data.bandai import MissingData
from experiments.trainer import DataError
from pfnn_jax.base.errors import InputError, MissingInput, guard
from pfnn_jax.base.outputs import OutputError
from pfnn_jax.body.rig import RigError
from pfnn_jax.io.bvh import BvhError


@pytest.mark.parametrize("cls", [BvhError, ClipError, DataError, RigError, OutputError, MissingData])
def test_every_boundary_error_is_an_input_error(cls):
    assert issubclass(cls, InputError)


def test_input_error_names_where():
    e = InputError("must be > 0, got -5", where="--frames")
    assert str(e) == "--frames: must be > 0, got -5" and e.where == "--frames"
    assert isinstance(MissingInput("x"), FileNotFoundError)


def test_guard_prints_one_line_and_exits_2(capsys):
    def bad():
        raise BvhError("clip.bvh", 12, "expected a number, got 'x'")

    assert guard("build_database", bad) == 2
    assert capsys.readouterr().err == "build_database: error: clip.bvh:12: expected a number, got 'x'\n"


def test_guard_names_the_file_of_an_os_error(capsys, tmp_path):
    assert guard("play", lambda: open(tmp_path / "missing.json")) == 2  # noqa: SIM115
    err = capsys.readouterr().err
    assert err.startswith("play: error: ") and "missing.json" in err and "No such file" in err


def test_guard_passes_return_codes_and_keeps_bugs():
    assert guard("x", lambda: 3) == 3 and guard("x", lambda: {"a": 1}) == 0
    with pytest.raises(ZeroDivisionError):
        guard("x", lambda: 1 / 0)
    with pytest.raises(ValueError, match="a bug"):  # a plain ValueError is not input: traceback
        guard("x", lambda: (_ for _ in ()).throw(ValueError("a bug")))
