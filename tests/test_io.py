"""The fast CSV writer reads back exactly as pandas' own ``to_csv`` does."""

from __future__ import annotations

import io

import hypothesis.strategies as st
import numpy as np
import pandas as pd
from hypothesis import given, settings

import harness.io
from harness.io import CSV_CHUNK, atomic_write_csv

SPECIAL = [0.0, -0.0, 5.0, -3.0, 1e-5, 1e-7, 1e15, 1e16, 1e22, 1e300, 5e-324, 0.1, 1 / 3]
SPECIAL += [1e9 - 1, 1e9, -(1e9 - 1), -1e9, 1e10, 123456789.0]  # the integer kernel's edge


def _pandas_round_trip(frame: pd.DataFrame) -> pd.DataFrame:
    return pd.read_csv(io.StringIO(frame.to_csv(index=False)))


def _ours_round_trip(frame: pd.DataFrame, tmp_path) -> pd.DataFrame:
    atomic_write_csv(tmp_path / "t.csv", frame)
    return pd.read_csv(tmp_path / "t.csv")


floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(SPECIAL))
ints = st.integers(-(2**62), 2**62)
floats32 = st.floats(allow_nan=True, allow_infinity=True, width=32)
# no "\r": pandas does not quote it (its line terminator is "\n"), so its own text does not
# read back; ours quotes it (test below)
text = st.one_of(st.none(), st.text(alphabet='ab ,"\n1.e', max_size=6))


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(0, 12),
    data=st.data(),
)
def test_mixed_frames_read_back_as_pandas_writes_them(tmp_path_factory, n, data):
    frame = pd.DataFrame(
        {
            "f": data.draw(st.lists(floats, min_size=n, max_size=n)),
            "f32": np.array(data.draw(st.lists(floats32, min_size=n, max_size=n)), np.float32),
            "i": np.array(data.draw(st.lists(ints, min_size=n, max_size=n)), np.int64),
            "b": np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)), bool),
            "s,t": pd.Series(data.draw(st.lists(text, min_size=n, max_size=n)), dtype=object),
        }
    )
    tmp = tmp_path_factory.mktemp("csv")
    pd.testing.assert_frame_equal(_ours_round_trip(frame, tmp), _pandas_round_trip(frame))


def test_single_columns_and_chunk_edges(tmp_path):
    for frame in (
        pd.DataFrame({"x": [np.nan, 1.0, np.nan]}),
        pd.DataFrame({"x": ["", "a", None]}),
        pd.DataFrame({"x": np.arange(CSV_CHUNK + 3, dtype=float) / 7}),
        # more chunks than the writer's threads look ahead: they must come out in order
        pd.DataFrame(
            {"x": np.arange(4 * CSV_CHUNK + 1) % 5 / 2, "i": np.arange(4 * CSV_CHUNK + 1)}
        ),
        pd.DataFrame({"x": np.zeros(0)}),
    ):
        pd.testing.assert_frame_equal(_ours_round_trip(frame, tmp_path), _pandas_round_trip(frame))


def test_carriage_returns_are_quoted_and_read_back(tmp_path):
    frame = pd.DataFrame({"s": ["a\rb", "c"], "v": [1, 2]})
    pd.testing.assert_frame_equal(_ours_round_trip(frame, tmp_path), frame)


def test_other_column_types_fall_back_to_pandas(tmp_path):
    frame = pd.DataFrame({"when": pd.to_datetime(["2026-12-13", "2026-12-14"]), "v": [1.5, 2.0]})
    atomic_write_csv(tmp_path / "d.csv", frame)
    assert (tmp_path / "d.csv").read_text() == frame.to_csv(index=False)


def test_chunks_of_one_value_are_written_as_each_value_would_be(tmp_path, monkeypatch):
    # columns constant over whole chunks (one field formatted per chunk) or nearly so:
    # the same bytes as formatting every value, and read back as pandas writes them
    n = 2 * CSV_CHUNK + 5
    zeros = np.zeros(n)
    zeros[CSV_CHUNK + 7] = -0.0  # 0.0 and -0.0: equal, but not the same bits
    frame = pd.DataFrame(
        {
            "model": np.array(["statue, v2"] * n, dtype=object),
            "zero": np.zeros(n),
            "signed": zeros,
            "nan": np.full(n, np.nan),
            "inf": np.full(n, -np.inf),
            "third": np.full(n, 1 / 3, np.float32),
            "i": np.full(n, 7, np.int32),
            "b": np.ones(n, bool),
            "none": np.array([None] * n, dtype=object),
            "mixed": np.array([1, True] * (n // 2) + [1], dtype=object),
            "x": np.arange(n) // CSV_CHUNK * 0.1,
        }
    )
    atomic_write_csv(tmp_path / "fast.csv", frame)
    monkeypatch.setattr("harness.io._constant", lambda values: False)
    atomic_write_csv(tmp_path / "each.csv", frame)
    assert (tmp_path / "fast.csv").read_bytes() == (tmp_path / "each.csv").read_bytes()
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "fast.csv"), _pandas_round_trip(frame))
    single = pd.DataFrame({"s": [""] * 3})  # a lone empty field is quoted
    pd.testing.assert_frame_equal(_ours_round_trip(single, tmp_path), _pandas_round_trip(single))


def test_columns_taken_by_index_are_written_as_each_value_would_be(tmp_path, monkeypatch):
    # the argmax columns' case: a table's values (NaN, ±inf, −0.0, ties) at an index column
    # (−1: the last); one chunk's column departs from the table and is formatted per value
    table = np.array([0.1, -0.0, 0.0, np.inf, -np.inf, 1 / 3, 1 / 3, 5.0, 1e22, np.nan])
    rng = np.random.default_rng(5)
    n = 3 * CSV_CHUNK + 11
    index = rng.integers(-1, len(table) - 1, n).astype(np.int32)
    column = table.take(index)
    column[CSV_CHUNK + 3] = 0.25
    frame = pd.DataFrame({"i": index, "v": column, "w": rng.random(n)})
    checked = []  # the chunks compared against the table (so the taken path ran)
    same_bits = harness.io._same_bits
    monkeypatch.setattr(
        "harness.io._same_bits", lambda a, b: checked.append(same := same_bits(a, b)) or same
    )
    atomic_write_csv(tmp_path / "taken.csv", frame, {"v": (table, "i")})
    assert sorted(checked) == [False, True, True, True]  # (chunks on two threads)
    atomic_write_csv(tmp_path / "each.csv", frame)
    assert (tmp_path / "taken.csv").read_bytes() == (tmp_path / "each.csv").read_bytes()
    pd.testing.assert_frame_equal(
        pd.read_csv(tmp_path / "taken.csv"), _pandas_round_trip(frame), check_dtype=False
    )


def test_arrow_string_columns_are_written_as_object_strings_are(tmp_path):
    # pandas' default ``str`` columns are formatted from their Arrow buffers: the same bytes
    # as the same strings in an object column, over chunks of one value and mixed ones
    n = 2 * CSV_CHUNK + 5
    names = ["statue, v2"] * n
    names[CSV_CHUNK + 3 : CSV_CHUNK + 7] = ['say "hi"', None, "two\nlines", ""]
    frame = pd.DataFrame({"model": pd.array(names, dtype="str"), "x": np.arange(n) * 0.5})
    assert isinstance(frame["model"].dtype, pd.StringDtype)
    atomic_write_csv(tmp_path / "arrow.csv", frame)
    atomic_write_csv(tmp_path / "object.csv", frame.astype({"model": object}))
    assert (tmp_path / "arrow.csv").read_bytes() == (tmp_path / "object.csv").read_bytes()
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "arrow.csv"), _pandas_round_trip(frame))
