"""Trajectory parsers on generated text: a parsed trajectory or a typed KeyshotError, never another exception.

The text mixes valid TUM, EuRoC csv and KITTI rows with garbage tokens, NaN and infinities, wrong column
counts, unicode, huge and tiny numbers, comments, blank lines, a byte-order mark, CRLF line ends, empty files
and bytes that are not UTF-8.
"""
from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest

from keyshot_torch.errors import KeyshotError
from keyshot_torch.sources.trajectory_io import read_euroc_csv, read_kitti, read_trajectory, read_tum
from keyshot_torch.types import Trajectory

hypothesis = pytest.importorskip("hypothesis", reason="hypothesis (dev dependency) is not installed")
from hypothesis import example, given, settings, strategies as st  # noqa: E402

PROPERTY = settings(max_examples=100, deadline=None, database=None, derandomize=True)

SPECIAL = ["nan", "NaN", "-nan", "inf", "-inf", "Infinity", "sNaN", "1e400", "-1e400", "1e999999999",
           "-1e999999999", "1e-999999999", "9223372036.854775808", "9223372036854775808", "-9223372036854775809",
           "1403715273262142976", "1403715273262142", "0x10", "1_000", "١٢٣", "１２", "-0", "+.5", ".", "e5", "",
           "1,5", "#", "\u00a0", "\ufeff1", "0" * 400, "1" + "0" * 30]


def number_text() -> st.SearchStrategy[str]:
    return st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                     st.floats(-2.0, 2.0).map(repr),
                     st.integers(-2**70, 2**70).map(str),
                     st.decimals(allow_nan=True, allow_infinity=True).map(str),
                     st.sampled_from(SPECIAL))


def token() -> st.SearchStrategy[str]:
    return st.one_of(number_text(), number_text(), st.text(max_size=6))


def valid_row(rng_seed: int, kind: str) -> str:
    rng = np.random.default_rng(rng_seed)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    p = rng.normal(size=3).tolist()
    if kind == "tum":
        return " ".join([f"{rng_seed * 0.05:.6f}", *map(repr, p), *map(repr, q.tolist())])
    if kind == "euroc":
        return ",".join([str(1403715273262142976 + rng_seed * 5_000_000), *map(repr, p), *map(repr, q.tolist())])
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    return " ".join(map(repr, np.column_stack([R, p]).reshape(-1).tolist()))


@st.composite
def lines(draw, kind: str) -> str:
    choice = draw(st.sampled_from(["valid", "valid", "valid", "tokens", "comment", "blank", "mutated"]))
    if choice == "valid":
        return valid_row(draw(st.integers(0, 10_000)), kind)
    if choice == "comment":
        return "#" + draw(st.text(max_size=20))
    if choice == "blank":
        return draw(st.sampled_from(["", " ", "\t", "\u00a0"]))
    separator = draw(st.sampled_from([" ", ",", "\t", "  ", ", "]))
    if choice == "tokens":
        return separator.join(draw(st.lists(token(), max_size=20)))
    fields = valid_row(draw(st.integers(0, 10_000)), kind).replace(",", " ").split()
    k = draw(st.integers(0, len(fields) - 1))
    fields[k] = draw(token())
    if draw(st.booleans()):
        del fields[draw(st.integers(0, len(fields) - 1))]
    return (", " if kind == "euroc" else " ").join(fields)


@st.composite
def files(draw) -> tuple[str, bytes]:
    kind = draw(st.sampled_from(["tum", "euroc", "kitti"]))
    if draw(st.integers(0, 9)) == 0:
        return kind, draw(st.binary(max_size=200))
    text = draw(st.sampled_from(["\n", "\r\n"])).join(draw(st.lists(lines(kind), max_size=12)))
    if draw(st.booleans()):
        text = "\ufeff" + text if draw(st.booleans()) else text + "\n"
    return kind, text.encode("utf-8", "surrogatepass")


def check_parsed(result, increasing: bool) -> None:
    if isinstance(result, Trajectory):
        assert result.t_ns.dtype == np.int64 and np.isfinite(result.positions_xyz).all()
        if result.t_s is not None:  # None for KITTI, which has no times
            assert result.t_s.shape == result.t_ns.shape and np.isfinite(result.t_s).all()
        np.testing.assert_allclose(np.linalg.norm(result.orientations_quat_wxyz, axis=1), 1.0, atol=1e-9)
        if increasing:
            assert np.all(np.diff(result.t_ns) > 0)
    else:
        assert result.ndim == 3 and result.shape[1:] == (4, 4) and np.isfinite(result).all()


@PROPERTY
@given(files())
# Found by this test or by hand; each once raised something else than a KeyshotError (or warned):
@example(("tum", b"1403715273262142976 0 0 0 0 0 0 1\n"))  # OverflowError: EuRoC-style ns stamps
@example(("tum", b"1e999999999 0 0 0 0 0 0 1\n"))  # decimal.Overflow
@example(("tum", b"0.0 0 0 0 1.3407807929942597e+154 0 0 1\n"))  # overflow in the quaternion norm
@example(("kitti", b" ".join([b"1e200"] * 12) + b"\n"))  # overflow in the rotation check
def test_parsers_give_a_trajectory_or_a_typed_error(file):
    kind, data = file
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"trajectory.{kind}"
        path.write_bytes(data)
        readers = {"tum": read_tum, "euroc": read_euroc_csv}
        calls = [(lambda: read_kitti(path), False)] if kind == "kitti" else \
            [(lambda order=order: readers[kind](path, order=order), order == "increasing")
             for order in ("increasing", "file")]
        calls += [(lambda order=order: read_trajectory(path, order=order), order == "increasing")
                  for order in ("increasing", "file")]
        for read, increasing in calls:
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # no numpy overflow or invalid-value warning either
                try:
                    result = read()
                except KeyshotError:
                    continue
            check_parsed(result, increasing)
