"""CSV tables (`qcar_jax._io.read_csv_columns`): NumPy's fast parse gives what Python's
``float`` gives row by row, and every row the fast parse refuses comes back with the
row-by-row message that names it."""

import numpy as np
import pytest

from qcar_jax._errors import QcarInputError
from qcar_jax._io import read_csv_columns


def _write(tmp_path, text):
    p = tmp_path / "t.csv"
    p.write_text(text)
    return p


def test_fast_parse_equals_float_row_by_row(tmp_path):
    rows = ["1.5, 2", " nan,inf", "1e3,+1", "-0,.5", "5.,-inf", "Infinity,1e500", "1_0,2"]
    cols = read_csv_columns(_write(tmp_path, "a,b\n# note\n\n" + "\n".join(rows) + "\n"), "t")
    ref = np.array([[float(x) for x in r.split(",")] for r in rows])
    np.testing.assert_array_equal(cols["a"], ref[:, 0])
    np.testing.assert_array_equal(cols["b"], ref[:, 1])


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("1,2\n3,x\n", "row 2, column 'b': 'x' is not a number"),
        ("1,2\n3\n", "row 2 has 1 fields, header has 2"),
        ("1,2 # x\n", "row 1, column 'b'"),
        ("1,0x10\n", "row 1, column 'b'"),
    ],
)
def test_refused_rows_are_named(tmp_path, body, message):
    with pytest.raises(QcarInputError, match=message.replace("(", r"\(")):
        read_csv_columns(_write(tmp_path, "a,b\n" + body), "t")
