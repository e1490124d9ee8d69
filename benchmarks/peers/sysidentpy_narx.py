"""The identification benchmark's peer: SysIdentPy's polynomial NARX, identified by FROLS.

sysidentpy 0.9.0 pins ``numpy<=2.3.5`` and piezolab runs numpy 2.4, so the peer lives in
its own virtualenv (``.venv-peers/sysidentpy``, from ``requirements-sysidentpy.txt``
beside this file) and this one file has two halves:

Runner side (imported by the benchmark, main venv, never imports sysidentpy)
    :func:`ensure_peer_venv` creates or reuses the peer venv; :func:`run_peer` writes the
    records to a temporary ``.npz``, runs this file as a script under the peer venv's
    python and returns the script's JSON result as a dict.

Peer side (``python -I sysidentpy_narx.py IN.npz OUT.json``, peer venv, never imports piezolab)
    Fits FROLS polynomial NARX models (``FROLS(...).fit(X=u, y=y)``) on the ``sweep``
    record over a grid of settings, chooses one by free-run error on held-out parts of
    the sweep, and reports the chosen model's free runs on ``validation`` and
    ``validation_nopulse``. A free run is ``predict(X=u, y=y0, steps_ahead=None)`` with
    only the first ``max_lag`` outputs given: the rest of ``y0`` is NaN, so a model that
    read past them would print NaN. The validation records never take part in the choice.

The choice (``holdout="both_ends"``, the default): the sweep is a decaying down-chirp, so
its tail alone (small, slow) says little about the large, fast part. Each setting is
fitted twice, once without the sweep's first quarter and once without its last quarter,
and free-run on the quarter it did not see (the tail's run starts from the measured
outputs just before it). Its score is the mean of the two held-out RMS errors. The
setting is then refitted on the whole sweep; a setting counts as diverged, and cannot be
chosen, if either held-out run or the refitted model's free run over the whole sweep
blows up (or, with ``stress_range``, a run on made-up inputs spanning the actuator's
range does). The refitted model of the lowest score is the peer. ``holdout="tail"``
holds out the tail only, as a single fold.

The grid (``DEFAULT_SETTINGS``; every key can be overridden through ``settings``):

* stage 1: polynomial degree 1-3 × ylag 1-4 × xlag 1-4 × model size, where the size is
  FROLS' own order selection by ``aic`` or ``bic`` (``n_info_values`` candidates) or a
  fixed ``n_terms`` of 1-20 (capped at the number of candidate regressors), all with
  ``LeastSquares`` on u and y scaled by the sweep's range to [0, 1] (FROLS conditioning);
* stage 2: the ``refine_top`` best stage-1 settings again with each of ``refine_variants``
  changed: ``RecursiveLeastSquares`` (FROLS' default estimator, λ = 0.98, and λ = 0.999),
  no scaling, scaling to [-1, 1], and fitting on the signals decimated by 2 and 3
  (block means; the free run is then linearly interpolated back to the full rate, so
  errors are counted at every sample).

A free run that is non-finite or leaves ``explode_factor`` × the sweep's output span
around its mean counts as diverged: its errors are ``null`` in the JSON.

Result JSON: ``max_err_um``, ``rms_err_um``, ``fit_pct`` (validation with pulses),
``max_err_nopulse_um``, ``rms_err_nopulse_um``, ``fit_pct_nopulse``, ``fit_seconds``
(the chosen model's ``fit`` call), ``settings`` (the chosen one, with its held-out
figures), ``terms`` (its regressors and parameters, in the units it was fitted in),
``diverged`` (the chosen model on either validation record, or nothing could be chosen),
``tried`` (one line per setting: its held-out figures, and as ``val_*`` its validation
figures, which the choice never reads), ``best_in_hindsight`` (the tried setting with
the smallest validation RMS error: an upper bound on the peer, not a fair pick),
``search_seconds``, ``search`` (the grid used) and counts. fit % = 100 (1 − ‖e‖ / ‖y − ȳ‖).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REQUIREMENTS = HERE / "requirements-sysidentpy.txt"
VENV_NAME = "sysidentpy"
STAMP_NAME = ".piezolab-peer-stamp"
RECORDS = ("sweep", "validation", "validation_nopulse")

DEFAULT_SETTINGS: dict = {
    "degrees": [1, 2, 3],
    "ylags": [1, 2, 3, 4],
    "xlags": [1, 2, 3, 4],
    # "aic"/"bic": FROLS order selection over n_info_values candidates; ints: fixed n_terms
    "sizes": ["aic", "bic", *range(1, 21)],
    "n_info_values": 20,
    "estimator": "ls",  # "ls", "rls" (λ = 0.98, SysIdentPy's default) or "rls:LAMBDA"
    "scale": "unit",  # "unit" [0, 1], "sym" [-1, 1], "none" (V and µm as given)
    "decimate": 1,
    # both_ends: two folds, each holding out holdout_fraction of the sweep (its head, then
    # its tail) and fitting on the rest; tail: one fold, the tail held out.
    "holdout": "both_ends",
    "holdout_fraction": 0.25,
    "refine_top": 8,
    "refine_variants": [
        {"estimator": "rls"},
        {"estimator": "rls:0.999"},
        {"scale": "none"},
        {"scale": "sym"},
        {"decimate": 2},
        {"decimate": 3},
    ],
    "explode_factor": 10.0,
    # [lo, hi] (V): also require a bounded free run on two made-up inputs spanning the
    # actuator's admissible range (the sweep stretched to [lo, hi], and seeded random
    # levels in [lo, hi] held 1-100 samples). No output is measured for them: only
    # blow-ups are screened out. None: no screen.
    "stress_range": None,
    "workers": 0,  # 0: one per CPU
}


# --------------------------------------------------------------------------------------
# shared helpers (numpy only; both venvs)
# --------------------------------------------------------------------------------------


def free_run_figures(y: np.ndarray, yhat: np.ndarray | None) -> dict:
    """Max and RMS error (units of y) and fit % of a free run; None where it diverged."""
    if yhat is None or not np.all(np.isfinite(yhat)):
        return {"max_err": None, "rms_err": None, "fit_pct": None, "diverged": True}
    e = np.asarray(yhat, float) - np.asarray(y, float)
    spread = float(np.linalg.norm(y - np.mean(y)))
    fit = 100.0 * (1.0 - float(np.linalg.norm(e)) / spread) if spread > 0 else None
    return {
        "max_err": float(np.max(np.abs(e))),
        "rms_err": float(np.sqrt(np.mean(e**2))),
        "fit_pct": fit,
        "diverged": False,
    }


def exploded(yhat: np.ndarray, y_ref: np.ndarray, factor: float) -> bool:
    """True if a free run is non-finite or leaves factor × span(y_ref) around its mean."""
    if not np.all(np.isfinite(yhat)):
        return True
    span = float(np.ptp(y_ref)) or 1.0
    return bool(np.max(np.abs(yhat - np.mean(y_ref))) > factor * span)


def json_safe(value):
    """Non-finite floats (and numpy scalars) to JSON: inf/nan become None."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def merged_settings(settings: dict | None) -> dict:
    unknown = set(settings or {}) - set(DEFAULT_SETTINGS)
    if unknown:
        raise ValueError(f"unknown peer settings {sorted(unknown)}; known: {sorted(DEFAULT_SETTINGS)}")
    merged = copy.deepcopy(DEFAULT_SETTINGS)
    merged.update(copy.deepcopy(settings or {}))
    return merged


# --------------------------------------------------------------------------------------
# runner side (main venv)
# --------------------------------------------------------------------------------------


def _base_python() -> str:
    return shutil.which("python3") or sys.executable


def requirements_hash(requirements: Path = REQUIREMENTS, python: str | None = None) -> str:
    """What the stamp records: sha256 of the requirements file and of the base python's version.

    The version is in it because a venv does not survive its base interpreter changing.
    """
    version = subprocess.run(
        [python or _base_python(), "-c", "import sys; print(sys.version)"],
        capture_output=True, text=True, check=True,
    ).stdout
    digest = hashlib.sha256(requirements.read_bytes())
    digest.update(version.encode())
    return digest.hexdigest()


def _venv_python(venv: Path) -> Path:
    return venv / "bin" / "python"


def ensure_peer_venv(root: Path = Path(".venv-peers"), *, requirements: Path = REQUIREMENTS) -> Path:
    """Create (or reuse) the peer venv ``root/sysidentpy``; return its python executable.

    The venv is reused when its stamp file holds :func:`requirements_hash`; otherwise
    (missing, half-built, the requirements or python3 changed) it is removed, made anew
    with ``python3 -m venv`` and pip-installs ``requirements``; the stamp is written last.
    Needs PyPI only when it (re)builds. A lock file serialises concurrent callers.
    """
    import fcntl

    root = Path(root).resolve()
    venv = root / VENV_NAME
    stamp = venv / STAMP_NAME
    base = _base_python()
    wanted = requirements_hash(requirements, base)
    root.mkdir(parents=True, exist_ok=True)
    with open(root / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if stamp.is_file() and stamp.read_text().strip() == wanted and _venv_python(venv).exists():
            return _venv_python(venv)
        start = time.monotonic()
        if venv.exists():
            print(f"peer venv {venv}: stale or incomplete, rebuilding", flush=True)
            shutil.rmtree(venv)
        print(f"peer venv {venv}: creating with {base} -m venv", flush=True)
        subprocess.run([base, "-m", "venv", str(venv)], check=True)
        print(f"peer venv {venv}: pip install -r {requirements.name}", flush=True)
        subprocess.run(
            [str(_venv_python(venv)), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
             "--no-input", "-r", str(requirements)],
            check=True,
        )
        stamp.write_text(wanted + "\n")
        print(f"peer venv {venv}: ready in {time.monotonic() - start:.1f} s", flush=True)
        return _venv_python(venv)


def run_peer(
    records: dict[str, tuple[np.ndarray, np.ndarray]],
    *,
    fs: float,
    settings: dict | None = None,
    timeout_s: float = 600,
    root: Path = Path(".venv-peers"),
) -> dict:
    """Identify the peer on ``records["sweep"]`` and free-run it on the validation records.

    ``records`` maps "sweep", "validation" and "validation_nopulse" to ``(u, y)`` (V, µm).
    ``settings`` overrides keys of :data:`DEFAULT_SETTINGS`. Returns the peer script's
    JSON result (see the module docstring). Raises RuntimeError if the script fails.
    """
    missing = [name for name in RECORDS if name not in records]
    if missing:
        raise ValueError(f"run_peer needs records {list(RECORDS)}; missing {missing}")
    merged = merged_settings(settings)
    python = ensure_peer_venv(root)
    with tempfile.TemporaryDirectory(prefix="piezolab-peer-") as tmp:
        data = Path(tmp) / "records.npz"
        out = Path(tmp) / "result.json"
        arrays = {}
        for name in RECORDS:
            u, y = records[name]
            u = np.asarray(u, dtype=np.float64).ravel()
            y = np.asarray(y, dtype=np.float64).ravel()
            if u.shape != y.shape:
                raise ValueError(f"record {name!r}: u has {u.size} samples, y {y.size}")
            arrays[f"{name}_u"], arrays[f"{name}_y"] = u, y
        arrays["fs"] = np.float64(fs)
        arrays["settings_json"] = np.array(json.dumps(merged))
        np.savez(data, **arrays)
        # -I: no PYTHONPATH, no user site, no script dir on sys.path: the peer cannot
        # reach piezolab or the main venv. One BLAS thread per worker process.
        env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
        env.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", MPLBACKEND="Agg")
        proc = subprocess.run(
            [str(python), "-I", str(Path(__file__).resolve()), str(data), str(out)],
            capture_output=True, text=True, timeout=timeout_s, env=env,
        )
        if proc.returncode != 0 or not out.is_file():
            raise RuntimeError(
                f"peer script failed (exit {proc.returncode}):\n{proc.stderr[-4000:]}"
            )
        return json.loads(out.read_text())


# --------------------------------------------------------------------------------------
# peer side (peer venv; imports sysidentpy, never piezolab)
# --------------------------------------------------------------------------------------

_DATA: dict = {}  # set in the parent before the worker pool forks


class _Transform:
    """Scaling (by the sweep's range) and decimation (block means) of one setting."""

    def __init__(self, scale: str, decimate: int, u_ref: np.ndarray, y_ref: np.ndarray):
        if scale not in ("unit", "sym", "none"):
            raise ValueError(f"scale must be unit, sym or none, not {scale!r}")
        self.d = int(decimate)
        if self.d < 1:
            raise ValueError("decimate must be >= 1")
        self.scale = scale

        def affine(ref):
            lo, hi = float(np.min(ref)), float(np.max(ref))
            span = (hi - lo) or 1.0
            if scale == "unit":
                return lo, span
            if scale == "sym":
                return (lo + hi) / 2, span / 2
            return 0.0, 1.0

        self.u0, self.us = affine(u_ref)
        self.y0, self.ys = affine(y_ref)

    def down(self, a: np.ndarray) -> np.ndarray:
        if self.d == 1:
            return a
        n = a.size // self.d
        return a[: n * self.d].reshape(n, self.d).mean(axis=1)

    def up(self, a: np.ndarray, n: int) -> np.ndarray:
        if self.d == 1:
            return a
        centres = np.arange(a.size) * self.d + (self.d - 1) / 2
        return np.interp(np.arange(n), centres, a)

    def u_in(self, u):
        return ((self.down(u) - self.u0) / self.us)[:, None]

    def y_in(self, y):
        return ((self.down(y) - self.y0) / self.ys)[:, None]

    def y_out(self, yhat_model, n):
        return self.up(yhat_model * self.ys + self.y0, n)


def _estimator(spec: str):
    from sysidentpy.parameter_estimation import LeastSquares, RecursiveLeastSquares

    if spec == "ls":
        return LeastSquares()
    if spec == "rls":
        return RecursiveLeastSquares()
    if spec.startswith("rls:"):
        return RecursiveLeastSquares(lam=float(spec.split(":", 1)[1]))
    raise ValueError(f"estimator must be ls, rls or rls:LAMBDA, not {spec!r}")


def _n_candidates(degree: int, ylag: int, xlag: int) -> int:
    return math.comb(ylag + xlag + degree, degree)


def _fit(setting: dict, u: np.ndarray, y: np.ndarray, tf: _Transform, n_info_values: int):
    """Fit one FROLS model; return (model, seconds)."""
    from sysidentpy.basis_function import Polynomial
    from sysidentpy.model_structure_selection import FROLS

    size = setting["size"]
    common = dict(
        ylag=setting["ylag"], xlag=setting["xlag"],
        basis_function=Polynomial(degree=setting["degree"]),
        estimator=_estimator(setting["estimator"]),
        model_type="NARMAX",
    )
    if size in ("aic", "bic"):
        n_info = min(n_info_values, _n_candidates(setting["degree"], setting["ylag"], setting["xlag"]))
        model = FROLS(order_selection=True, info_criteria=size, n_info_values=n_info, **common)
    else:
        model = FROLS(order_selection=False, n_terms=int(size), **common)
    start = time.perf_counter()
    model.fit(X=tf.u_in(u), y=tf.y_in(y))
    return model, time.perf_counter() - start


def _free_run(model, tf: _Transform, u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Free-run simulation of (u, y) at full rate, given only the first max_lag outputs."""
    x = tf.u_in(u)
    y0 = np.full((x.shape[0], 1), np.nan)
    y0[: model.max_lag] = tf.y_in(y)[: model.max_lag]
    with np.errstate(all="ignore"):
        yhat = model.predict(X=x, y=y0, steps_ahead=None)[:, 0]
        return tf.y_out(yhat, u.size)


SETTING_KEYS = ("degree", "ylag", "xlag", "size", "estimator", "scale", "decimate")


def _folds(n: int, n_hold: int, mode: str) -> list[tuple[str, slice, slice]]:
    """(name, samples fitted on, samples free-run on) of each holdout fold of the sweep."""
    tail = ("tail", slice(0, n - n_hold), slice(n - n_hold, n))
    head = ("head", slice(n_hold, n), slice(0, n_hold))
    if mode == "tail":
        return [tail]
    if mode == "both_ends":
        return [head, tail]
    raise ValueError(f"holdout must be both_ends or tail, not {mode!r}")


def _held_out_run(model, tf: _Transform, u: np.ndarray, y: np.ndarray, test: slice) -> np.ndarray:
    """Free run over ``test``: started from the measured outputs just before it, if any.

    Returns the prediction for the test samples that were not given as initial outputs.
    """
    margin = tf.d * model.max_lag
    start = max(test.start - margin, 0)
    yhat = _free_run(model, tf, u[start : test.stop], y[start : test.stop])
    return yhat[test.start - start :] if test.start >= margin else yhat[margin:]


def _validation_figures(model, tf: _Transform) -> dict:
    d = _DATA
    out: dict = {}
    diverged = False
    for name, suffix in (("validation", ""), ("validation_nopulse", "_nopulse")):
        u, y = d[f"{name}_u"], d[f"{name}_y"]
        yhat = _free_run(model, tf, u, y)
        bad = exploded(yhat, d["sweep_y"], d["settings"]["explode_factor"])
        figures = free_run_figures(y, None if bad else yhat)
        diverged |= figures["diverged"]
        out[f"max_err{suffix}_um"] = figures["max_err"]
        out[f"rms_err{suffix}_um"] = figures["rms_err"]
        out[f"fit_pct{suffix}"] = figures["fit_pct"]
    out["diverged"] = diverged
    return out


def _evaluate(setting: dict) -> dict:
    """One setting: its holdout folds' free runs, then the model refitted on the whole sweep.

    The entry's ``holdout_*`` figures (mean RMS and worst max error over the folds) are
    what the choice reads; ``diverged`` is true if any fold's free run, the refitted
    model's free run over the whole sweep, or (with ``stress_range``) a stress run blew
    up. ``val_*``: the refitted model on the validation records, reported so that a
    reader can see how the choice compares with the best setting in hindsight; the
    choice never reads them.
    """
    import warnings

    d = _DATA
    s = d["settings"]
    u, y = d["sweep_u"], d["sweep_y"]
    factor = s["explode_factor"]
    entry = dict(setting)
    try:
        tf = _Transform(setting["scale"], setting["decimate"], u, y)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            diverged = False
            rms, worst = {}, 0.0
            for name, fit_on, test in _folds(u.size, d["n_hold"], s["holdout"]):
                model, _ = _fit(setting, u[fit_on], y[fit_on], tf, s["n_info_values"])
                yhat = _held_out_run(model, tf, u, y, test)
                y_test = y[test][y[test].size - yhat.size :]
                bad = exploded(yhat, y, factor)
                figures = free_run_figures(y_test, None if bad else yhat)
                rms[name] = figures["rms_err"]
                diverged |= figures["diverged"]
                worst = None if worst is None or figures["diverged"] else max(worst, figures["max_err"])
            model, seconds = _fit(setting, u, y, tf, s["n_info_values"])
            whole = _free_run(model, tf, u, y)
            diverged |= exploded(whole, y, factor)
            entry["n_terms"] = int(len(model.final_model))
            entry["fit_s"] = round(seconds, 4)
            if d.get("stress_inputs") is not None:
                margin = tf.d * model.max_lag
                stress_ok = True
                for stress in d["stress_inputs"]:
                    u_s = np.concatenate([u[:margin], stress])
                    y_s = np.concatenate([y[:margin], np.full(stress.size, np.nan)])
                    stress_ok &= not exploded(_free_run(model, tf, u_s, y_s), y, factor)
                entry["stress_ok"] = bool(stress_ok)
                diverged |= not stress_ok
            val = _validation_figures(model, tf)
    except Exception as error:  # a setting that cannot be fitted is reported, not fatal
        entry.update(failed=f"{type(error).__name__}: {error}"[:200], diverged=True,
                     holdout_rms_um=None, holdout_max_um=None)
        return entry
    entry.update(
        diverged=diverged,
        holdout_rms_um=None if diverged else float(np.mean(list(rms.values()))),
        holdout_max_um=None if diverged else worst,
        holdout_rms_by_fold_um=rms,
        sweep_rms_um=free_run_figures(y, None if exploded(whole, y, factor) else whole)["rms_err"],
        val_max_um=val["max_err_um"],
        val_rms_um=val["rms_err_um"],
        val_max_nopulse_um=val["max_err_nopulse_um"],
    )
    return entry


def _stage1(s: dict) -> list[dict]:
    settings = []
    for degree in s["degrees"]:
        for ylag in s["ylags"]:
            for xlag in s["xlags"]:
                n_cand = _n_candidates(degree, ylag, xlag)
                for size in s["sizes"]:
                    if not isinstance(size, str) and int(size) > n_cand:
                        continue
                    settings.append(dict(degree=degree, ylag=ylag, xlag=xlag, size=size,
                                         estimator=s["estimator"], scale=s["scale"],
                                         decimate=s["decimate"]))
    return settings


def _key(setting: dict) -> tuple:
    return tuple(str(setting[k]) for k in SETTING_KEYS)


def _score(entry: dict) -> float:
    """What the choice minimises: the mean held-out free-run RMS error (inf if it diverged)."""
    if entry.get("diverged") or entry.get("holdout_rms_um") is None:
        return math.inf
    return entry["holdout_rms_um"]


def _map(settings: list[dict], workers: int) -> list[dict]:
    if workers <= 1 or len(settings) < 4:
        return [_evaluate(setting) for setting in settings]
    import multiprocessing

    with multiprocessing.get_context("fork").Pool(workers) as pool:
        return pool.map(_evaluate, settings, chunksize=max(1, len(settings) // (8 * workers)))


def _terms(model) -> list:
    from sysidentpy.utils.display_results import results

    rows = results(model.final_model, model.theta, model.err, len(model.final_model),
                   theta_precision=6, err_precision=6, dtype="sci")
    return [[row[0], float(row[1])] for row in rows]


def _stress_inputs(s: dict) -> list[np.ndarray] | None:
    if s["stress_range"] is None:
        return None
    lo, hi = (float(v) for v in s["stress_range"])
    u = _DATA["sweep_u"]
    stretched = lo + (u - u.min()) / (np.ptp(u) or 1.0) * (hi - lo)
    rng = np.random.default_rng(0)
    steps = np.repeat(rng.uniform(lo, hi, u.size), rng.integers(1, 101, u.size))[: u.size]
    return [stretched, steps]


VALIDATION_KEYS = ("max_err_um", "rms_err_um", "fit_pct", "max_err_nopulse_um", "rms_err_nopulse_um",
                   "fit_pct_nopulse")


def peer_main(data_path: str, out_path: str) -> dict:
    import warnings

    start = time.perf_counter()
    with np.load(data_path) as npz:
        for name in RECORDS:
            _DATA[f"{name}_u"] = npz[f"{name}_u"]
            _DATA[f"{name}_y"] = npz[f"{name}_y"]
        _DATA["fs"] = float(npz["fs"])
        s = merged_settings(json.loads(str(npz["settings_json"])))
    _DATA["settings"] = s
    n = _DATA["sweep_u"].size
    _DATA["n_hold"] = n_hold = int(round(n * s["holdout_fraction"]))
    if not 20 < n_hold < n // 2:
        raise SystemExit(f"sweep of {n} samples is too short for holdout_fraction {s['holdout_fraction']}")
    _DATA["stress_inputs"] = _stress_inputs(s)
    workers = s["workers"] or os.cpu_count() or 1

    tried = _map(_stage1(s), workers)
    seen = {_key(entry) for entry in tried}
    best = sorted((e for e in tried if math.isfinite(_score(e))), key=_score)[: s["refine_top"]]
    refine = []
    for entry in best:
        for variant in s["refine_variants"]:
            setting = {k: entry[k] for k in SETTING_KEYS}
            setting.update(variant)
            if _key(setting) not in seen:
                seen.add(_key(setting))
                refine.append(setting)
    tried += _map(refine, workers)

    result: dict = {
        "peer": "sysidentpy 0.9.0 FROLS polynomial NARX",
        "fs": _DATA["fs"],
        "n_sweep": n,
        "n_holdout_per_fold": n_hold,
        "search": s,
    }
    ranked = sorted((e for e in tried if math.isfinite(_score(e))), key=_score)
    if not ranked:
        result.update({k: None for k in VALIDATION_KEYS})
        result.update(fit_seconds=None, settings=None, terms=None, diverged=True)
    else:
        setting = {k: ranked[0][k] for k in SETTING_KEYS}
        tf = _Transform(setting["scale"], setting["decimate"], _DATA["sweep_u"], _DATA["sweep_y"])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model, seconds = _fit(setting, _DATA["sweep_u"], _DATA["sweep_y"], tf, s["n_info_values"])
            val = _validation_figures(model, tf)
        result.update({k: val[k] for k in VALIDATION_KEYS})
        chosen = dict(setting)
        chosen.update({k: ranked[0][k] for k in ("n_terms", "holdout_rms_um", "holdout_max_um",
                                                   "holdout_rms_by_fold_um", "sweep_rms_um")})
        result.update(fit_seconds=seconds, settings=chosen, terms=_terms(model), diverged=val["diverged"])
    # Hindsight, for the reader only: the tried setting with the smallest validation RMS
    # error among those that stayed finite on both validation records. Not a fair pick.
    hindsight = [e for e in tried if e.get("val_rms_um") is not None and e.get("val_max_nopulse_um") is not None]
    result["best_in_hindsight"] = min(hindsight, key=lambda e: e["val_rms_um"]) if hindsight else None
    result["n_tried"] = len(tried)
    result["n_diverged_on_sweep"] = sum(bool(e.get("diverged")) for e in tried)
    result["n_diverged_on_validation"] = sum(
        e.get("val_rms_um") is None or e.get("val_max_nopulse_um") is None for e in tried)
    result["search_seconds"] = time.perf_counter() - start
    result["tried"] = tried
    Path(out_path).write_text(json.dumps(json_safe(result), allow_nan=False) + "\n")
    return result


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(f"usage: {Path(sys.argv[0]).name} RECORDS.npz RESULT.json (run by run_peer)")
    peer_main(sys.argv[1], sys.argv[2])
