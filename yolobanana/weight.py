"""Bunch weight models: linear regressions of weight (kg) on bunch measurements (seed 002 §2.5, §3.3).

A model is ``W = intercept + Σ coef_i · x_i`` over named features, each a key of the measurement
record: ``w_mm, h_mm, P, S_mm2, V_mm3, Sc_mm2, Vc_mm3, Sp_mm2, Vp_mm3``. The ten models of the seed's
Tables 2–3 are available with the paper's coefficients by their names (``"h"``, ``"Vp"``,
``"h+Vp"`` ...); :meth:`WeightModel.fit` fits any ``+``-joined combination to a user's weighed
bunches with scikit-learn and reports R² (Eq. 9) and RMSE (Eq. 10) on a held-out split.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np

from . import metrics as _metrics
from .atomic import write_text
from .errors import InputError, path_argument

#: Short variable names of the paper -> record keys.
FEATURES = {
    "w": "w_mm",
    "h": "h_mm",
    "P": "P",
    "S": "S_mm2",
    "V": "V_mm3",
    "Sc": "Sc_mm2",
    "Vc": "Vc_mm3",
    "Sp": "Sp_mm2",
    "Vp": "Vp_mm3",
}

#: Seed 002 Table 2 (one variable) and Table 3 (two variables): name -> (intercept, coefficients,
#: the paper's R², RMSE kg on its 45 modelling bunches).
PAPER_MODELS = {
    "w": (4.201, (0.0345,), 0.141, 3.501),
    "h": (-2.393, (0.0269,), 0.787, 1.745),
    "S": (1.722, (7.181e-5,), 0.682, 2.128),
    "Sp": (9.439, (4.921e-5,), 0.697, 2.081),
    "V": (8.615, (8.137e-8,), 0.512, 2.637),
    "Vp": (7.245, (2.471e-7,), 0.534, 2.577),
    "h+S": (-2.584, (0.0224, 1.459e-5), 0.811, 1.661),
    "h+V": (-2.11, (0.0235, 1.699e-8), 0.813, 1.653),
    "h+Sp": (-2.163, (0.0219, 1.081e-5), 0.812, 1.658),
    "h+Vp": (-2.301, (0.0233, 5.331e-8), 0.814, 1.647),
}

DEFAULT_MODEL = "h+Vp"
FORMAT = "yolobanana.weight_model"
FORMAT_VERSION = 1


def parse_model_name(name: str) -> tuple[str, ...]:
    """``"h+Vp"`` -> ``("h", "Vp")``; accepts record keys too (``"h_mm+Vp_mm3"``). ValueError if unknown."""
    keys = {v: k for k, v in FEATURES.items()}
    parts = [p.strip() for p in str(name).split("+")]
    out = []
    for p in parts:
        short = p if p in FEATURES else keys.get(p)
        if short is None:
            raise ValueError(f"unknown weight-model variable {p!r} (known: {', '.join(FEATURES)})")
        if short in out:
            raise ValueError(f"variable {short!r} repeated in model {name!r}")
        out.append(short)
    return tuple(out)


def derived_features(row: Mapping) -> dict:
    """Fill in ``S, V, Sc, Vc, Sp, Vp`` from ``h_mm, w_mm`` (and ``P``) where a row lacks them."""
    out = dict(row)
    h, w, p = out.get("h_mm"), out.get("w_mm"), out.get("P")
    if h is None or w is None:
        return out
    h, w = float(h), float(w)
    out.setdefault("S_mm2", w * h)
    out.setdefault("V_mm3", w * w * h)
    out.setdefault("Sc_mm2", 0.5 * math.pi * w * h)
    out.setdefault("Vc_mm3", 0.25 * math.pi * w * w * h)
    if p is not None:
        out.setdefault("Sp_mm2", w * h * float(p))
        out.setdefault("Vp_mm3", 0.5 * w * w * h * float(p))
    return out


#: The ``source`` of :meth:`WeightModel.paper`'s models.
PAPER_SOURCE = "seed 002 Tables 2-3"


def shipped_weight_model_path() -> Path:
    """The weight model the pipeline uses by default, shipped as a ``fit-weight`` JSON (the paper's
    ``h+Vp``: ``yolobanana/assets/models/weight-h+Vp.json``; a template for editing by hand, too)."""
    from importlib import resources

    return Path(str(resources.files("yolobanana") / "assets" / "models" / f"weight-{DEFAULT_MODEL}.json"))


@dataclass(frozen=True)
class WeightModel:
    """``W [kg] = intercept + Σ coef_i · feature_i``; ``variables`` are short names (``"h"``, ``"Vp"``)."""

    variables: tuple[str, ...]
    coef: tuple[float, ...]
    intercept: float
    source: str = "custom"
    metrics: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        if len(self.variables) != len(self.coef) or not self.variables:
            raise ValueError("a weight model needs one coefficient per variable, at least one")
        parse_model_name("+".join(self.variables))
        if not all(math.isfinite(c) for c in (*self.coef, self.intercept)):
            raise ValueError("weight-model coefficients must be finite")

    @property
    def name(self) -> str:
        return "+".join(self.variables)

    @property
    def keys(self) -> tuple[str, ...]:
        """The record keys the model reads, in coefficient order."""
        return tuple(FEATURES[v] for v in self.variables)

    @classmethod
    def paper(cls, name: str = DEFAULT_MODEL) -> WeightModel:
        """One of the ten models of seed 002 Tables 2–3 with the paper's coefficients."""
        if name not in PAPER_MODELS:
            raise ValueError(f"no paper model {name!r}; the paper's are {', '.join(PAPER_MODELS)}")
        intercept, coef, r2, rmse = PAPER_MODELS[name]
        return cls(parse_model_name(name), tuple(coef), intercept, source=PAPER_SOURCE,
                   metrics={"paper_r2": r2, "paper_rmse_kg": rmse})

    def __str__(self) -> str:
        pairs = zip(self.coef, self.keys, strict=True)
        terms = " ".join(f"{'+' if c >= 0 else '-'} {abs(c):.6g}·{k}" for c, k in pairs)
        return f"W = {self.intercept:.6g} {terms} (kg)"

    def design(self, rows: Sequence[Mapping]) -> np.ndarray:
        """(N, K) float64 matrix of this model's features; missing or ``None`` values -> nan."""
        out = np.full((len(rows), len(self.keys)), np.nan)
        for i, row in enumerate(rows):
            full = derived_features(row)
            for j, key in enumerate(self.keys):
                v = full.get(key)
                out[i, j] = np.nan if v is None else float(v)
        return out

    def predict(self, measurements):
        """Weight in kg: a mapping -> float, a sequence of mappings -> (N,) array; ``nan`` where a
        needed value is missing or ``None``."""
        if isinstance(measurements, Mapping):
            return float(self.predict([measurements])[0])
        return self.predict_matrix(self.design(list(measurements)))

    def predict_matrix(self, x: np.ndarray) -> np.ndarray:
        """Weights (N,) kg from a design matrix (N, K) in this model's variable order, summed term by
        term from the intercept, so the value is the paper's formula to the last bit."""
        out = np.full(len(x), self.intercept)
        for j, c in enumerate(self.coef):
            out = out + c * x[:, j]
        return out

    # -- fitting ---------------------------------------------------------------------------------

    @classmethod
    def fit(cls, rows: Sequence[Mapping], weights, *, model: str = DEFAULT_MODEL, test_size: float = 0.2,
            seed: int = 0) -> WeightModel:
        """Fit ``model`` to weighed bunches; the returned model's ``metrics`` hold R²/RMSE of the
        training and held-out parts. See :func:`fit` for the arguments and the full result."""
        return fit(rows, weights, model=model, test_size=test_size, seed=seed).model

    # -- persistence -----------------------------------------------------------------------------

    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "name": self.name,
            "variables": list(self.variables),
            "keys": list(self.keys),
            "coef": list(self.coef),
            "intercept": self.intercept,
            "units": "kg from mm, mm^2, mm^3",
            "source": self.source,
            "metrics": self.metrics,
        }

    def save(self, path: str | PathLike) -> None:
        """Write the model as JSON, atomically (temp file, then rename)."""
        path = Path(path)
        text = json.dumps(self.to_dict(), indent=2, allow_nan=True) + "\n"
        write_text(path, text)

    @classmethod
    def from_dict(cls, data, path=None) -> WeightModel:
        """Inverse of :meth:`to_dict`, validating; raises :class:`InputError` naming ``path``."""
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise InputError(f"not a yolobanana weight model (missing \"format\": \"{FORMAT}\")", path)
        if data.get("version") != FORMAT_VERSION:
            raise InputError(f"unsupported weight-model version {data.get('version')!r}", path)
        for key in ("variables", "coef", "intercept"):
            if key not in data:
                raise InputError(f"weight model lacks '{key}'", path)
        variables, coef, intercept = data["variables"], data["coef"], data["intercept"]
        if not isinstance(variables, list) or not all(isinstance(v, str) for v in variables):
            raise InputError("'variables' must be a list of names", path)
        numbers = coef if isinstance(coef, list) else [coef]
        if not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in (*numbers, intercept)):
            raise InputError("'coef' must be a list of numbers and 'intercept' a number", path)
        metrics_ = data.get("metrics", {})
        try:
            return cls(tuple(variables), tuple(float(c) for c in coef), float(intercept),
                       source=str(data.get("source", "custom")), metrics=dict(metrics_ or {}))
        except ValueError as exc:
            raise InputError(str(exc), path) from None

    @classmethod
    def load(cls, path: str | PathLike) -> WeightModel:
        """Read a model written by :meth:`save`; :class:`InputError` on a missing or malformed file."""
        path = path_argument(path, "WeightModel.load")
        if not path.is_file():
            raise InputError("weight-model file not found", path)
        try:
            data = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"malformed JSON ({getattr(exc, 'msg', exc)})", path) from None
        return cls.from_dict(data, path)


@dataclass
class FitResult:
    """A fitted model with the data it saw: measured ``y`` and estimated ``pred`` (kg) for every kept
    row, and the indices of the training and held-out parts."""

    model: WeightModel
    y: np.ndarray
    pred: np.ndarray
    train_idx: np.ndarray
    test_idx: np.ndarray

    def plot(self, path: str | PathLike, title: str | None = None) -> None:
        """Measured-vs-estimated scatter plot (as seed 002 Fig. 10) as a PNG."""
        plot_measured_vs_estimated(
            self.y, self.pred, path, parts={"train": self.train_idx, "held-out": self.test_idx},
            title=title or f"{self.model.name}: {self.model}",
        )


def fit(rows: Sequence[Mapping], weights, *, model: str = DEFAULT_MODEL, test_size: float = 0.2,
        seed: int = 0) -> FitResult:
    """Least-squares fit (scikit-learn ``LinearRegression``) of ``weights`` (kg) on ``rows``.

    ``test_size``: the held-out fraction in [0, 1) (0 = fit on everything, no held-out part),
    split with ``train_test_split(random_state=seed)``. Rows with a missing feature or weight are
    dropped. Returns a :class:`FitResult` with the model and the R²/RMSE of both parts.
    """
    from sklearn.linear_model import LinearRegression
    from sklearn.model_selection import train_test_split

    variables = parse_model_name(model)
    rows = [rows] if isinstance(rows, (str, PathLike)) else list(rows)  # a file name: refused below
    if not all(isinstance(r, Mapping) for r in rows):
        raise InputError("fit takes rows of measurements (dicts with keys such as h_mm and Vp_mm3); fit_csv "
                         "reads them from a CSV")
    probe = WeightModel(variables, (0.0,) * len(variables), 0.0)
    x = probe.design(rows)
    y = np.asarray(weights, dtype=np.float64).ravel()
    if len(y) != len(x):
        raise ValueError(f"{len(x)} rows but {len(y)} weights")
    keep = np.all(np.isfinite(x), axis=1) & np.isfinite(y)
    x, y = x[keep], y[keep]
    if not 0.0 <= test_size < 1.0:
        raise ValueError(f"test_size must be in [0, 1), got {test_size}")
    idx = np.arange(len(y))
    if test_size > 0:
        if len(y) < len(variables) + 3:
            raise ValueError(f"{len(y)} usable rows are too few for a held-out split (test_size 0 fits on all)")
        train_idx, test_idx = train_test_split(idx, test_size=test_size, random_state=seed)
    else:
        train_idx, test_idx = idx, idx[:0]
    # as many rows as parameters fit them exactly whatever the weights: R² 1 would say nothing
    if len(train_idx) <= len(variables) + 1:
        raise ValueError(f"{len(train_idx)} training rows cannot fit {len(variables) + 1} parameters "
                         f"(at least {len(variables) + 2} are needed, one more than the parameters)")
    # The features span mm to mm³ (h ~ 1e3, V ~ 1e8): fitted raw, the design's singular values differ by
    # so much that the solver's rank cut drops one of them and the fit is not the least-squares one. Each
    # column is fitted divided by its scale, and its coefficient divided by it afterwards.
    scale = np.abs(x[train_idx]).max(axis=0)
    scale[~(scale > 0)] = 1.0
    reg = LinearRegression().fit(x[train_idx] / scale, y[train_idx])
    fitted = WeightModel(variables, tuple(float(c) for c in reg.coef_ / scale), float(reg.intercept_), source="fit")
    pred = fitted.predict_matrix(x)
    parts = {"train": train_idx, "test": test_idx}
    scores = {}
    for part, ids in parts.items():
        if len(ids):
            scores[part] = {"n": int(len(ids)), "r2": _metrics.r2(y[ids], pred[ids]),
                            "rmse_kg": _metrics.rmse(y[ids], pred[ids])}
    fitted.metrics.update(
        {"seed": int(seed), "test_size": float(test_size), "dropped_rows": int((~keep).sum()), **scores}
    )
    return FitResult(fitted, y, pred, train_idx, test_idx)


#: A column only ``yolobanana run --out FILE.csv`` writes (:data:`yolobanana.results_io.CSV_KEYS`).
RUN_CSV_COLUMN = "bunch_status"


def read_csv(path: str | PathLike, target: str = "weight_kg") -> tuple[list[dict], np.ndarray]:
    """Read a CSV of measurements (record keys as columns) and weighed kilograms (the ``target`` column,
    ``weight_kg`` by default); returns (rows, weights).

    Empty cells become ``None``. Raises :class:`InputError` on a missing file, no ``target`` column,
    no rows or a cell that is not a number, and on ``yolobanana run``'s own CSV read with the default
    target: there ``weight_kg`` is the pipeline's estimate, and a model fitted to it would only learn
    the model that made it. Add the scale's kilograms as a column and name it as ``target``.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("CSV file not found", path)
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            fields = reader.fieldnames or []
            raw = list(reader)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"not a readable CSV ({exc})", path) from None
    if target not in fields:
        raise InputError(f"no '{target}' column (columns: {', '.join(fields) or 'none'})", path)
    if target == "weight_kg" and RUN_CSV_COLUMN in fields:
        raise InputError("this is 'yolobanana run' output: its weight_kg column is the pipeline's estimate, not a "
                         "weighed mass; add your scale's kilograms as a column and name it with --target COLUMN",
                         path)
    if not raw:
        raise InputError("no data rows", path)
    known = set(FEATURES.values()) | {target}
    rows, weights = [], []
    for line, rec in enumerate(raw, start=2):
        row = {}
        for key, value in rec.items():
            if key not in known:
                continue
            value = (value or "").strip()
            if value == "":
                row[key] = None
                continue
            try:
                row[key] = float(value)
            except ValueError:
                raise InputError(f"line {line}: column '{key}' is not a number: {value!r}", path) from None
        weights.append(np.nan if row.get(target) is None else row.pop(target))
        row.pop(target, None)
        rows.append(row)
    return rows, np.asarray(weights, dtype=np.float64)


def fit_csv(path, *, model: str = DEFAULT_MODEL, test_size: float = 0.2, seed: int = 0,
            target: str = "weight_kg") -> FitResult:
    """:func:`read_csv` then :meth:`WeightModel.fit`; a CSV lacking the model's columns is an InputError."""
    rows, weights = read_csv(path, target)
    variables = parse_model_name(model)
    have = set().union(*(derived_features(r).keys() for r in rows))
    missing = [FEATURES[v] for v in variables if FEATURES[v] not in have]
    if missing:
        raise InputError(f"model {model!r} needs column(s) {', '.join(missing)}", path)
    try:
        return fit(rows, weights, model=model, test_size=test_size, seed=seed)
    except ValueError as exc:
        raise InputError(str(exc), path) from None


def plot_measured_vs_estimated(measured, estimated, path, *, parts: dict | None = None,
                               title: str = "") -> None:
    """Scatter of estimated against measured weight (kg) with the y = x line, R² and RMSE per part."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    measured = np.asarray(measured, dtype=np.float64)
    estimated = np.asarray(estimated, dtype=np.float64)
    parts = parts or {"all": np.arange(len(measured))}
    fig, ax = plt.subplots(figsize=(5.5, 5), dpi=120)
    for (label, ids), marker in zip(parts.items(), ("o", "^", "s", "D"), strict=False):
        ids = np.asarray(ids, dtype=np.int64)
        if len(ids) == 0:
            continue
        text = f"{label} (n={len(ids)})"
        if len(ids) >= 2:
            text += f": R²={_metrics.r2(measured[ids], estimated[ids]):.3f}, " \
                    f"RMSE={_metrics.rmse(measured[ids], estimated[ids]):.3f} kg"
        ax.scatter(measured[ids], estimated[ids], marker=marker, alpha=0.75, label=text)
    lo = float(np.nanmin([measured.min(), estimated.min()]))
    hi = float(np.nanmax([measured.max(), estimated.max()]))
    pad = 0.05 * (hi - lo or 1.0)
    ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], "k--", lw=1, label="y = x")
    ax.set_xlabel("measured weight (kg)")
    ax.set_ylabel("estimated weight (kg)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)
