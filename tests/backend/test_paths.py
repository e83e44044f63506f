import os

import pytest

from backend.errors import PathOutsideRootError
from backend.paths import resolve_inside


def test_relative_paths_resolve_under_first_root(tmp_path):
    (tmp_path / "data" / "ocid").mkdir(parents=True)
    assert resolve_inside("ocid", [tmp_path / "data"]) == (tmp_path / "data" / "ocid").resolve()


def test_dotdot_and_absolute_escapes_are_refused(tmp_path):
    root = tmp_path / "data"
    root.mkdir()
    with pytest.raises(PathOutsideRootError, match="outside the allowed roots"):
        resolve_inside("../secret", [root])
    with pytest.raises(PathOutsideRootError):
        resolve_inside("/etc/passwd", [root])


def test_symlink_out_of_root_is_refused(tmp_path):
    root = tmp_path / "data"
    root.mkdir()
    outside = tmp_path / "outside"
    outside.mkdir()
    os.symlink(outside, root / "link")
    with pytest.raises(PathOutsideRootError):
        resolve_inside("link", [root])


def test_second_root_is_allowed(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    assert resolve_inside(b / "x", [a, b]) == (b / "x").resolve()
