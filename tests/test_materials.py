"""Material laws: the paper's fit rule, tension-only behaviour, energy = integral of force, bad CSVs."""

import numpy as np
import pytest

from simdata import materials as M


def test_fit_rule_picks_lowest_order():
    x = np.linspace(0, 1.5, 60)
    y = 0.4 * x - 0.3 * x**2 + 0.2 * x**3  # exact cubic
    order, coef = M.select_order(x, y)
    assert order == 3
    np.testing.assert_allclose(coef, [0.4, -0.3, 0.2], atol=1e-9)
    # the chosen order meets 1 %, the one below does not
    y2 = np.tanh(3 * x) + 0.1 * x**4
    n, c = M.select_order(x, y2)
    assert n > 1
    fit = sum(ci * x ** (k + 1) for k, ci in enumerate(c))
    assert np.linalg.norm(fit - y2) < 0.01 * y2.max()
    V = np.stack([x**k for k in range(1, n)], 1)
    lower = V @ np.linalg.lstsq(V, y2, rcond=None)[0]
    assert np.linalg.norm(lower - y2) >= 0.01 * y2.max()


def test_default_rubber_law():
    law = M.load_rubber(natural_length=0.05)
    assert 1 <= law.order <= 12
    l0 = law.natural_length
    # tension-only: zero force and energy at and below the natural length
    slack = np.array([0.5, 0.9, 1.0]) * l0
    assert np.all(law.force(slack) == 0) and np.all(law.energy(slack) == 0)
    # positive and increasing over the working range
    lengths = np.linspace(1.05, 2.5, 50) * l0
    assert np.all(law.force(lengths) > 0) and np.all(np.diff(law.force(lengths)) > 0)


@pytest.mark.parametrize("stretch", [1.02, 1.3, 1.59, 2.0, 2.55, 2.8])
def test_force_is_derivative_of_energy(stretch):
    law = M.load_rubber(natural_length=0.05)
    l, h = stretch * 0.05, 1e-7
    fd = (law.energy(l + h) - law.energy(l - h)) / (2 * h)
    assert fd == pytest.approx(law.force(l), rel=1e-5)


def test_muscle_eq10_slack_and_energy():
    m = M.load_muscle()
    l0 = 0.46
    assert np.all(m.force(np.array([0.40, 0.45]), l0, 0.0) == 0)  # no pressure, no pull
    gmax, rmax = m.params(0.4e6)
    assert m.force(l0, l0, 0.4e6) == pytest.approx(gmax)  # Eq. 10 at l = l0
    assert m.force(l0 * (1 - rmax), l0, 0.4e6) == pytest.approx(0, abs=1e-12)
    short = l0 * (1 - rmax) - 0.01  # shorter than fully contracted: slack
    assert m.force(short, l0, 0.4e6) == 0 and m.energy(short, l0, 0.4e6) == 0
    for l in (0.40, 0.42, 0.45):
        fd = (m.energy(l + 1e-7, l0, 0.4e6) - m.energy(l - 1e-7, l0, 0.4e6)) / 2e-7
        assert fd == pytest.approx(m.force(l, l0, 0.4e6), rel=1e-6)
    with pytest.raises(ValueError, match="outside the muscle table"):
        m.params(0.9e6)


def test_hysteresis_is_averaged(tmp_path):
    p = tmp_path / "rubber_thread.csv"
    s = np.linspace(1, 2, 11)
    rows = ["stretch,load_N,branch"] + [f"{a},{2 * (a - 1)},loading" for a in s] + [f"{a},{1 * (a - 1)},unloading" for a in s]
    p.write_text("\n".join(rows) + "\n")
    law = M.load_rubber(p, natural_length=0.1)
    assert law.order == 1 and law.coef[0] == pytest.approx(1.5)  # mean of 2 and 1 N per unit stretch


@pytest.mark.parametrize("text, fragment", [
    ("stretch,load\n1.0,0.0\n", "header lacks column(s) load_N, branch"),
    ("stretch,load_N,branch\n1.0,0.0,loading\n1.1,abc,loading\n", ":3: column 'load_N' is not a float"),
    ("stretch,load_N,branch\n1.0,0.0,loading\n1.1,0.1\n", ":3: expected 3 fields, got 2"),
    ("stretch,load_N,branch\n1.0,0.0,loading\n1.1,0.1,sideways\n", ":3: branch must be"),
    ("stretch,load_N,branch\n", "no data rows"),
    ("stretch,load_N,branch\n1.0,0,loading\n1.1,nan,loading\n", "not finite"),
])
def test_bad_rubber_csv_names_file_and_line(tmp_path, text, fragment):
    p = tmp_path / "rubber_thread.csv"
    p.write_text(text)
    with pytest.raises(M.MaterialError) as err:
        M.load_rubber(p)
    msg = str(err.value)
    assert str(p) in msg and fragment in msg and "\n" not in msg


def test_missing_tables(tmp_path):
    with pytest.raises(M.MaterialError, match="file not found"):
        M.load_materials(tmp_path)
