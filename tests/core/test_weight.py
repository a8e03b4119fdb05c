"""Weight models: the paper's formulas, fitting against known truth, JSON round trips, CSV and plot."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from yolobanana.errors import InputError
from yolobanana.weight import PAPER_MODELS, WeightModel, fit, fit_csv, parse_model_name, read_csv

# The paper's Tables 2-3 transcribed independently of the module: name -> formula.
PAPER = {
    "w": lambda m: 0.0345 * m["w_mm"] + 4.201,
    "h": lambda m: 0.0269 * m["h_mm"] - 2.393,
    "S": lambda m: 7.181e-5 * m["S_mm2"] + 1.722,
    "Sp": lambda m: 4.921e-5 * m["Sp_mm2"] + 9.439,
    "V": lambda m: 8.137e-8 * m["V_mm3"] + 8.615,
    "Vp": lambda m: 2.471e-7 * m["Vp_mm3"] + 7.245,
    "h+S": lambda m: -2.584 + 0.0224 * m["h_mm"] + 1.459e-5 * m["S_mm2"],
    "h+V": lambda m: -2.11 + 0.0235 * m["h_mm"] + 1.699e-8 * m["V_mm3"],
    "h+Sp": lambda m: -2.163 + 0.0219 * m["h_mm"] + 1.081e-5 * m["Sp_mm2"],
    "h+Vp": lambda m: -2.301 + 0.0233 * m["h_mm"] + 5.331e-8 * m["Vp_mm3"],
}


def measurement(h, w, p):
    s = w * h
    return {
        "h_mm": h,
        "w_mm": w,
        "P": p,
        "S_mm2": s,
        "V_mm3": w * s,
        "Sp_mm2": s * p,
        "Vp_mm3": 0.5 * w * s * p,
    }


def test_default_paper_model_reproduces_the_formula_exactly():
    m = WeightModel.paper()
    assert m.name == "h+Vp" and m.keys == ("h_mm", "Vp_mm3")
    rng = np.random.default_rng(0)
    for h, vp in rng.uniform([400, 1e7], [1200, 9e7], size=(50, 2)):
        assert m.predict({"h_mm": h, "Vp_mm3": vp}) == -2.301 + 0.0233 * h + 5.331e-8 * vp


@pytest.mark.parametrize("name", sorted(PAPER))
def test_all_ten_paper_models_match_tables_2_and_3(name):
    m = WeightModel.paper(name)
    rows = [
        measurement(h, w, p) for h, w, p in [(650.0, 380.0, 0.7), (900.0, 450.0, 0.62), (1100.0, 500.0, 0.8)]
    ]
    assert np.allclose(m.predict(rows), [PAPER[name](r) for r in rows], rtol=1e-12, atol=0)
    assert m.metrics["paper_r2"] == PAPER_MODELS[name][2]


def test_predict_shapes_missing_values_and_derived_features():
    m = WeightModel.paper("h+Vp")
    out = m.predict([measurement(800.0, 400.0, 0.7), {"h_mm": 800.0, "Vp_mm3": None}, {"h_mm": 800.0}])
    assert out.shape == (3,) and np.isfinite(out[0]) and np.isnan(out[1])
    # Vp is derived from h, w and P when the mapping lacks it (Eq. 6 and 8).
    assert m.predict({"h_mm": 800.0, "w_mm": 400.0, "P": 0.7}) == pytest.approx(
        m.predict(measurement(800.0, 400.0, 0.7)), rel=1e-12
    )
    assert isinstance(m.predict(measurement(800.0, 400.0, 0.7)), float)


def test_model_names():
    assert parse_model_name("h+Vp") == ("h", "Vp")
    assert parse_model_name("h_mm + Sp_mm2") == ("h", "Sp")
    for bad in ("h+X", "h+h", ""):
        with pytest.raises(ValueError):
            parse_model_name(bad)
    with pytest.raises(ValueError, match="no paper model"):
        WeightModel.paper("P")


def synthetic(n, seed, coef=(0.025, 6.0e-8), intercept=-1.5, noise=0.3):
    rng = np.random.default_rng(seed)
    h = rng.uniform(450, 1150, n)
    w = rng.uniform(300, 520, n)
    p = rng.uniform(0.5, 0.9, n)
    rows = [measurement(*v) for v in zip(h, w, p, strict=True)]
    vp = np.array([r["Vp_mm3"] for r in rows])
    weights = intercept + coef[0] * h + coef[1] * vp + rng.normal(0, noise, n)
    return rows, weights


def test_fit_recovers_known_coefficients_from_noisy_data():
    rows, weights = synthetic(600, seed=3)
    model = WeightModel.fit(rows, weights, model="h+Vp", test_size=0.25, seed=7)
    assert model.coef[0] == pytest.approx(0.025, rel=0.03)
    assert model.coef[1] == pytest.approx(6.0e-8, rel=0.06)
    assert model.intercept == pytest.approx(-1.5, abs=0.25)
    assert model.metrics["train"]["n"] == 450 and model.metrics["test"]["n"] == 150
    # Held-out RMSE near the noise level; R² and RMSE agree with a direct computation.
    assert 0.25 < model.metrics["test"]["rmse_kg"] < 0.36
    res = fit(rows, weights, model="h+Vp", test_size=0.25, seed=7)
    t = res.test_idx
    resid = res.y[t] - res.pred[t]
    assert res.model.metrics["test"]["rmse_kg"] == pytest.approx(math.sqrt(np.mean(resid**2)))
    ss_tot = np.sum((res.y[t] - res.y[t].mean()) ** 2)
    assert res.model.metrics["test"]["r2"] == pytest.approx(1 - np.sum(resid**2) / ss_tot)
    # Same as an ordinary least-squares solve on the training part (numpy as the oracle).
    x = np.column_stack([np.ones(len(res.train_idx)), res.model.design([rows[i] for i in res.train_idx])])
    beta = np.linalg.lstsq(x, res.y[res.train_idx], rcond=None)[0]
    assert np.allclose([res.model.intercept, *res.model.coef], beta, rtol=1e-6)


@pytest.mark.parametrize("model", ["h+V", "h+Vp", "h+w+P"])
def test_fit_is_the_least_squares_solution_when_the_features_differ_by_five_orders_of_magnitude(model):
    """h in mm (~1e3) beside V or Vp in mm³ (~1e8): fitted on raw columns, scikit-learn's rank cut dropped
    h's direction and returned W ≈ 8 + 4.5e-8·V for a weight exactly −2 + 0.02·h (R² −8 on taller bunches)."""
    rng = np.random.default_rng(1)
    h = rng.uniform(600, 900, 30)
    rows = [{"h_mm": v, "w_mm": 0.5 * v + 40 * np.cos(v), "P": 0.5 + 0.1 * np.sin(v)} for v in h]
    res = fit(rows, -2.0 + 0.02 * h, model=model, test_size=0.0)
    x = np.column_stack([np.ones(len(h)), res.model.design(rows)])
    beta = np.linalg.lstsq(x, -2.0 + 0.02 * h, rcond=None)[0]
    assert np.allclose([res.model.intercept, *res.model.coef], beta, rtol=1e-6, atol=1e-12)
    assert res.model.coef[0] == pytest.approx(0.02, rel=1e-6) and res.model.intercept == pytest.approx(-2.0)
    taller = [{"h_mm": v, "w_mm": 0.5 * v, "P": 0.55} for v in (1100.0, 1300.0)]
    assert res.model.predict(taller) == pytest.approx([20.0, 24.0], rel=1e-6)


def test_fit_split_is_seeded():
    rows, weights = synthetic(60, seed=1)
    a = fit(rows, weights, model="h", test_size=0.2, seed=5)
    b = fit(rows, weights, model="h", test_size=0.2, seed=5)
    c = fit(rows, weights, model="h", test_size=0.2, seed=6)
    assert a.test_idx.tolist() == b.test_idx.tolist() != c.test_idx.tolist()
    assert a.model.coef == b.model.coef


def test_fit_takes_rows_and_names_fit_csv_for_a_file():
    with pytest.raises(InputError, match="fit takes rows of measurements .* fit_csv reads them from a CSV"):
        fit("weighed.csv", [1.0, 2.0])
    with pytest.raises(InputError, match="fit takes rows of measurements"):
        fit(np.ones((3, 2)), [1.0, 2.0, 3.0])


def test_fit_rejects_too_few_rows():
    rows, weights = synthetic(3, seed=1)
    with pytest.raises(ValueError, match="too few for a held-out split"):
        fit(rows, weights, model="h+Vp", test_size=0.2)
    # as many rows as parameters: an exact fit (R² 1) whatever the weights, so refused
    with pytest.raises(ValueError, match="3 training rows cannot fit 3 parameters .at least 4 are needed"):
        fit(rows, weights, model="h+Vp", test_size=0)
    rows, weights = synthetic(4, seed=1)
    assert len(fit(rows, weights, model="h+Vp", test_size=0).train_idx) == 4


def test_saved_model_loads_to_identical_predictions(tmp_path):
    rows, weights = synthetic(200, seed=2)
    model = WeightModel.fit(rows, weights, model="h+Sp", seed=1)
    path = tmp_path / "model.json"
    model.save(path)
    loaded = WeightModel.load(path)
    assert loaded == model and loaded.metrics == json.loads(json.dumps(model.metrics))
    assert np.array_equal(loaded.predict(rows), model.predict(rows))
    paper = tmp_path / "paper.json"
    WeightModel.paper().save(paper)
    assert WeightModel.load(paper).predict(rows[0]) == WeightModel.paper().predict(rows[0])


HEAD = '{"format": "yolobanana.weight_model", "version": 1, '


@pytest.mark.parametrize(
    "content, message",
    [
        ("{", "malformed JSON"),
        ("[]", "not a yolobanana weight model"),
        ('{"format": "yolobanana.weight_model", "version": 9}', "unsupported"),
        ('{"format": "yolobanana.weight_model", "version": 1, "variables": ["h"], "coef": [1]}', "intercept"),
        (
            HEAD + '"variables": ["q"], "coef": [1], "intercept": 0}',
            "unknown weight-model variable",
        ),
        (
            HEAD + '"variables": ["h"], "coef": [NaN], "intercept": 0}',
            "finite",
        ),
        (
            '{"format": "yolobanana.weight_model", "version": 1, "variables": ["h", "w"], "coef": [1],'
            ' "intercept": 0}',
            "one coefficient per variable",
        ),
    ],
)
def test_load_rejects_malformed_models(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(InputError, match=message) as err:
        WeightModel.load(path)
    assert str(path) in str(err.value)


def test_load_refuses_what_is_not_a_path():
    with pytest.raises(InputError, match="WeightModel.load takes a path .str or os.PathLike., got int"):
        WeightModel.load(42)


def write_csv(path, rows, weights, keys):
    lines = [",".join([*keys, "weight_kg"])]
    for r, w in zip(rows, weights, strict=True):
        lines.append(",".join([*(repr(float(r[k])) for k in keys), repr(float(w))]))
    path.write_text("\n".join(lines) + "\n")


def test_fit_csv_derives_missing_columns_and_matches_fit(tmp_path):
    rows, weights = synthetic(120, seed=4)
    path = tmp_path / "weighed.csv"
    write_csv(path, rows, weights, ["h_mm", "w_mm", "P"])  # no Vp_mm3 column: derived
    read, w = read_csv(path)
    assert len(read) == 120 and np.array_equal(w, weights)
    via_csv = fit_csv(path, model="h+Vp", seed=3)
    direct = fit(rows, weights, model="h+Vp", seed=3)
    assert np.allclose(via_csv.model.coef, direct.model.coef, rtol=1e-9)


@pytest.mark.parametrize(
    "text, message",
    [
        ("h_mm,w_mm\n1,2\n", "no 'weight_kg' column"),
        ("h_mm,weight_kg\n", "no data rows"),
        ("h_mm,weight_kg\n800,abc\n", "line 2: column 'weight_kg' is not a number"),
        ("w_mm,weight_kg\n400,12\n", "needs column"),
    ],
)
def test_bad_csv_files(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        fit_csv(path, model="h")


def test_scatter_plot_is_a_png(tmp_path):
    rows, weights = synthetic(40, seed=5)
    res = fit(rows, weights, model="h+Vp", seed=0)
    out = tmp_path / "fit.png"
    res.plot(out)
    data = out.read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 10_000


def test_the_shipped_weight_model_file_is_the_papers_h_plus_vp():
    from yolobanana.weight import shipped_weight_model_path

    shipped = WeightModel.load(shipped_weight_model_path())
    assert shipped == WeightModel.paper() and shipped.metrics == WeightModel.paper().metrics
