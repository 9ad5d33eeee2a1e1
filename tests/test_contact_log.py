"""A unilateral `qcar simulate` CSV (with its `contact` column) is a fit log as it is."""

import numpy as np
import pytest

from qcar_jax import read_log
from qcar_jax._errors import QcarInputError


def test_contact_column_is_accepted_not_fitted(tmp_path):
    t = np.arange(200) * 1e-3
    z = 0.01 * np.sin(30 * t)
    x1 = -0.01 + 0.02 * np.sin(30 * t)
    contact = (x1 <= 0).astype(int)
    p = tmp_path / "sim.csv"
    rows = "\n".join(
        f"{float(a)!r},{float(b)!r},{float(c)!r},{d}"
        for a, b, c, d in zip(t, z, x1, contact, strict=True)
    )
    p.write_text("t,z,x1,contact\n" + rows + "\n")
    log = read_log(p)
    assert log.channels == ("x1",)
    np.testing.assert_array_equal(np.asarray(log.channel("x1")), x1)
    # any other unknown column is still an error naming it
    q = tmp_path / "bad.csv"
    q.write_text("t,z,x1,contakt\n" + rows + "\n")
    with pytest.raises(QcarInputError, match="contakt"):
        read_log(q)
