"""Tests of cm_bnb_ros.io.ecd.read_event_file (the events file of ``cm-bnb solve``: an
events.txt-style text file or an .npz) and its errors, which name the file, the line and
what was expected."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cm_bnb_ros.errors import InputError
from cm_bnb_ros.io.ecd import EventFileError, is_npz_file, read_event_file
from cm_bnb_ros.io.text_tables import line_of_row

GOOD = "0.001 1 2 1\n0.002 3 4 0\n"
EXPECTED = "expected 4 whitespace-separated numbers 't x y p' (seconds, pixel x, pixel y, polarity 0/1)"


def _txt(tmp_path: Path, text: str | bytes, name: str = "ev.txt") -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


def _npz(tmp_path: Path, name: str = "ev.npz", **arrays) -> Path:
    p = tmp_path / name
    np.savez(p, **{k: np.asarray(v) for k, v in arrays.items()})
    return p


# ================================================================================== good
def test_text_file_values_and_dtypes(tmp_path: Path) -> None:
    p = _txt(tmp_path, "\ufeff# t x y p\n" + GOOD + "\n0.003 5 6 1  # trailing\n")
    t, x, y, pol = read_event_file(p)
    assert t.tolist() == [0.001, 0.002, 0.003] and t.dtype == np.float64
    assert x.tolist() == [1, 3, 5] and y.tolist() == [2, 4, 6]
    assert x.dtype == np.int64 and y.dtype == np.int64        # integer-valued: int64
    assert pol.tolist() == [1, 0, 1] and pol.dtype == np.int8
    assert not is_npz_file(p) and line_of_row(p, 2) == 5      # text: rows have line numbers
    assert read_event_file(str(p))[0].shape == (3,)
    # sub-pixel coordinates stay float64; tabs and CRLF line ends are fine
    t, x, y, _ = read_event_file(_txt(tmp_path, b"0.1\t3.5 4 1\r\n0.2 5 6 0\r\n", "f.txt"))
    assert x.dtype == np.float64 and x.tolist() == [3.5, 5.0] and y.dtype == np.int64
    # coordinates too large for int64 pixels stay float
    assert read_event_file(_txt(tmp_path, "0.1 3e12 1 1\n", "big.txt"))[1].dtype == np.float64


def test_npz_file_matches_the_text_file(tmp_path: Path) -> None:
    txt = read_event_file(_txt(tmp_path, GOOD))
    p = _npz(tmp_path, t=[0.001, 0.002], x=[1, 3], y=[2.0, 4.0], p=[True, False])
    assert is_npz_file(p)
    got = read_event_file(p)
    for a, b in zip(txt, got):
        np.testing.assert_array_equal(a, b)
        assert a.dtype == b.dtype
    # the zip signature, not the name, makes an .npz
    renamed = tmp_path / "events.dat"
    p.rename(renamed)
    assert is_npz_file(renamed) and read_event_file(renamed)[1].tolist() == [1, 3]


# =================================================================================== bad
@pytest.mark.parametrize("name, text, message", [
    ("malformed.txt", GOOD + "0.003 abc 4 1\n", f"line 3: column x is 'abc', not a number; {EXPECTED}"),
    ("underscore.txt", GOOD + "0.003 1_0 4 1\n", "line 3: column x is '1_0', not a number"),
    ("columns3.txt", "# h\n" + GOOD + "\n0.003 4 1\n",
     "line 5: expected 4 columns 't x y p', got 3 ('0.003 4 1')"),
    ("columns5.txt", "0.1 1 2 1 7\n", "line 1: expected 4 columns 't x y p', got 5 ('0.1 1 2 1 7')"),
    ("nan.txt", GOOD + "nan 1 2 1\n", "line 3: column t is 'nan', not a finite number"),
    ("polarity.txt", GOOD + "0.003 1 2 2\n", "line 3: polarity p is '2'; expected 0 or 1"),
    ("polarity_half.txt", "0.003 1 2 0.5\n", "line 1: polarity p is '0.5'; expected 0 or 1"),
    ("binary.txt", b"0.1 1 2 1\n\xff\xfe\x00 1\n", f"line 2: not UTF-8 text; {EXPECTED}"),
    ("empty.txt", "", "no events (the file is empty or holds only comments and blank lines); "
                      f"{EXPECTED.replace('expected ', 'expected lines of ')}"),
    ("comments.txt", "# only a comment\n\n   \n", "no events (the file is empty"),
])
def test_bad_text_files(tmp_path: Path, name: str, text: str | bytes, message: str) -> None:
    p = _txt(tmp_path, text, name)
    with pytest.raises(EventFileError) as info:
        read_event_file(p)
    assert str(info.value).startswith(f"{p}: {message}")
    assert isinstance(info.value, InputError)


@pytest.mark.parametrize("name, arrays, message", [
    ("missing.npz", {"t": [0.1], "x": [1]}, "the .npz lacks array(s) y, p (it has: t, x); "
                                            "expected arrays t, x, y, p"),
    ("ragged.npz", {"t": [0.1, 0.2], "x": [1], "y": [1], "p": [1]},
     "arrays t, x, y, p must have equal lengths; got t=2, x=1, y=1, p=1"),
    ("nan.npz", {"t": [0.1, np.nan], "x": [1, 2], "y": [1, 2], "p": [1, 0]},
     "array t has 1 non-finite value(s) (first at index 1"),
    ("pol.npz", {"t": [0.1, 0.2], "x": [1, 2], "y": [1, 2], "p": [1, 3]},
     "polarity p[1] is np.int64(3); expected 0 or 1"),
    ("empty.npz", {"t": [], "x": [], "y": [], "p": []}, "no events (the arrays t, x, y, p are empty)"),
    ("2d.npz", {"t": [[0.1]], "x": [[1]], "y": [[1]], "p": [[1]]},
     "array t must be 1-D; got shape (1, 1)"),
    ("str.npz", {"t": ["a"], "x": [1], "y": [1], "p": [1]}, "array t must be numeric; got dtype <U1"),
])
def test_bad_npz_files(tmp_path: Path, name: str, arrays: dict, message: str) -> None:
    p = _npz(tmp_path, name, **arrays)
    with pytest.raises(EventFileError) as info:
        read_event_file(p)
    assert str(info.value).startswith(f"{p}: {message}")


def test_unreadable_missing_and_directory(tmp_path: Path) -> None:
    fake = _txt(tmp_path, b"not a zip archive", "fake.npz")
    with pytest.raises(EventFileError, match=r"fake.npz: not a readable \.npz archive of arrays"):
        read_event_file(fake)
    zipped = _txt(tmp_path, b"PK\x03\x04garbage", "zip.dat")
    with pytest.raises(EventFileError, match=r"not a readable \.npz archive .*not a zip file"):
        read_event_file(zipped)
    missing = tmp_path / "nope.txt"
    with pytest.raises(EventFileError) as info:
        read_event_file(missing)
    assert str(info.value) == f"events file {str(missing)!r} does not exist"
    with pytest.raises(EventFileError, match="is a directory, not a file"):
        read_event_file(tmp_path)
    with pytest.raises(EventFileError, match="does not exist"):
        is_npz_file(missing)
