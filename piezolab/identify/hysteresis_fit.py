"""Step 2's hysteresis block: four families of Ĥ fitted to reconstructed (ŵ1, ŵ2) (XT §3.3).

Each family is an estimator of scikit-learn's shape: keyword-only settings checked against
a table in ``fit(w1, w2) -> self``; ``w1``, ``w2`` are one record (1-D arrays) or a list
of records, each starting at rest. Learned: ``model_`` (simulate(w1) -> w2),
``inverse_model_`` (simulate(w2) -> w1, XT §4.1), ``fit_seconds_`` and the family's own
diagnostics.

- :class:`ExpandedInputNN` — XT eq. 24–25, trained with :func:`levenberg_marquardt`
  first series-parallel (the paper), then, when the free run is unstable or much worse,
  on the free-run error; its inverse is a second network with backlash-inverse operators.
- :class:`GeneralizedPI` — plays with a static polynomial output map; weights by NNLS,
  the polynomial by variable projection; analytic inverse.
- :class:`BoucWenFit` — rate-independent Bouc–Wen by nonlinear least squares on the
  path; exact inverse.
- :class:`DiscretePreisach` — ramp hysterons on a grid over the data's range; weights by
  regularised NNLS; exact inverse per sample.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any, Callable, Iterator, Sequence

import numpy as np
from scipy.optimize import least_squares, nnls
from scipy.signal import lfilter

from piezolab.hysteresis import kp_hysterons, play_from_rest
from piezolab.identify._settings import Limit, NotFittedError, SettingsError, validate_settings
from piezolab.models.hysteresis_models import (
    BoucWenHysteresis,
    ExpandedInputNNHysteresis,
    GeneralizedPIHysteresis,
    PreisachHysteresis,
    _poly_inverse,
    _poly_out,
    lag,
    poly_reach,
)

__all__ = ["BoucWenFit", "DiscretePreisach", "ExpandedInputNN", "GeneralizedPI", "LMResult", "NotFittedError", "fit_inverse",
           "levenberg_marquardt", "single_threaded_blas"]


@functools.cache
def _blas_thread_setters() -> tuple:
    """``openblas_set_num_threads_local`` of the OpenBLAS builds numpy and scipy ship (if any)."""
    import numpy
    import scipy

    setters = []
    for package in (numpy, scipy):
        folder = os.path.join(os.path.dirname(package.__file__), os.pardir, f"{package.__name__}.libs")
        for path in sorted(glob.glob(os.path.join(folder, "*openblas*.so*"))):
            try:
                fn = ctypes.CDLL(path).openblas_set_num_threads_local
            except (OSError, AttributeError):
                continue
            fn.restype, fn.argtypes = ctypes.c_int, [ctypes.c_int]
            setters.append(fn)
    return tuple(setters)


@contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Run the enclosed code with one BLAS thread in the calling thread (best effort, no-op
    without OpenBLAS). The matrices here are ~10⁴ × 10²: one thread is as fast, and
    multithreaded OpenBLAS on a busy 2-core machine was measured 3–30× slower."""
    setters = _blas_thread_setters()
    previous = [fn(1) for fn in setters]
    try:
        yield
    finally:
        for fn, value in zip(setters, previous):
            fn(value)


def _single_blas(method):
    @functools.wraps(method)
    def wrapper(*args, **kwargs):
        with single_threaded_blas():
            return method(*args, **kwargs)

    return wrapper




Records = list[tuple[np.ndarray, np.ndarray]]


def _single(w) -> bool:
    if isinstance(w, np.ndarray):
        return w.ndim == 1
    return isinstance(w, (list, tuple)) and len(w) > 0 and np.isscalar(w[0])


def as_records(w1, w2) -> Records:
    """One record (two 1-D arrays) or lists of records → [(w1, w2), …], checked."""
    if _single(w1):
        w1, w2 = [w1], [w2]
    if len(w1) != len(w2) or not len(w1):
        raise ValueError(f"w1, w2: the same number (≥ 1) of records is required, got {len(w1)} and {len(w2)}")
    out = []
    for i, (x, y) in enumerate(zip(w1, w2)):
        x, y = np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(y, dtype=np.float64)
        if x.ndim != 1 or x.shape != y.shape or x.shape[0] < 10:
            raise ValueError(f"record {i}: w1, w2 must be 1-D of equal length ≥ 10, got {x.shape}, {y.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ValueError(f"record {i}: samples must be finite")
        out.append((x, y))
    return out


class _Estimator:
    _limits: dict[str, Limit] = {}
    _choices: dict[str, tuple] = {}

    def get_params(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in (*self._limits, *self._choices)}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self.get_params().items())})"

    def _validate(self) -> None:
        validate_settings(self, self._limits)
        for name, options in self._choices.items():
            if getattr(self, name) not in options:
                raise SettingsError(type(self).__name__, name, f"must be one of {list(options)}, "
                                    f"got {getattr(self, name)!r}", f"one of {list(options)}")

    def _fitted_on(self, records: Records, **extra) -> dict[str, Any]:
        return {"estimator": type(self).__name__, "n_records": len(records),
                "n_samples": int(sum(len(x) for x, _ in records)), "settings": self.get_params(), **extra}

    def simulate(self, w1) -> np.ndarray:
        if not hasattr(self, "model_"):
            raise NotFittedError(f"This {type(self).__name__} is not fitted yet: call fit(w1, w2) first")
        return self.model_.simulate(w1)


# --------------------------------------------------------------------------- Levenberg–Marquardt


@dataclass
class LMResult:
    p: np.ndarray
    mse_trace: list[float]  # MSE at the start and after every accepted epoch
    n_epochs: int
    stop_reason: str  # "goal" | "gradient" | "plateau" | "damping" | "max_epochs"
    mu: float


def levenberg_marquardt(fun: Callable, p0: np.ndarray, *, max_epochs: int = 100, mu: float = 1e-3,
                        mu_factor: float = 10.0, mu_max: float = 1e10, tol: float = 1e-5,
                        patience: int = 3, goal: float = 0.0, grad_tol: float = 1e-10,
                        lower: np.ndarray | None = None, upper: np.ndarray | None = None) -> LMResult:
    """Levenberg–Marquardt on e(p) = target − model(p) (XT ref. [29], Marquardt's scaling).

    ``fun(p, jacobian)`` returns e, or (e, J) with J = ∂model/∂p when ``jacobian``. An
    epoch solves (JᵀJ + μ·diag(JᵀJ)) δ = Jᵀe; an error decrease is accepted and μ divided
    by ``mu_factor``, otherwise μ is multiplied and the step retried. Stops at MSE ≤
    ``goal``; when every column of J is orthogonal to e within ``grad_tol`` (cosine, as
    MINPACK's gtol: "gradient"); after ``patience`` consecutive epochs with a relative
    decrease below ``tol`` ("plateau"); when μ > ``mu_max`` ("damping": no step lowers the
    error); or at ``max_epochs``. ``lower``/``upper``: box bounds, enforced by
    projecting each candidate onto the box.
    """
    p = np.asarray(p0, dtype=np.float64).copy()
    e, jac = fun(p, True)
    mse = float(e @ e) / len(e)
    trace = [mse]
    slow, epochs, reason = 0, 0, "max_epochs"
    while epochs < max_epochs:
        if mse <= goal:
            reason = "goal"
            break
        grad = jac.T @ e
        a = jac.T @ jac
        diag = np.diag(a).copy()
        if np.max(np.abs(grad) / (np.sqrt(diag) * np.sqrt(float(e @ e)) + 1e-300)) <= grad_tol:
            reason = "gradient"
            break
        diag += 1e-12 * max(float(diag.max()), 1e-300)
        accepted = False
        while mu <= mu_max:
            try:
                step = np.linalg.solve(a + mu * np.diag(diag), grad)
            except np.linalg.LinAlgError:
                mu *= mu_factor
                continue
            candidate = p + step
            if lower is not None or upper is not None:
                candidate = np.clip(candidate, lower, upper)
                step = candidate - p
            e_new = fun(candidate, False)
            mse_new = float(e_new @ e_new) / len(e_new)
            if np.isfinite(mse_new) and mse_new < mse:
                accepted = True
                break
            mu *= mu_factor
        if not accepted:
            reason = "damping"
            break
        mu = max(mu / mu_factor, 1e-15)
        p = p + step
        epochs += 1
        slow = slow + 1 if (mse - mse_new) < tol * mse else 0
        e, jac = fun(p, True)
        mse = mse_new
        trace.append(mse)
        if slow >= patience:
            reason = "plateau"
            break
    return LMResult(p, trace, epochs, reason, mu)


# --------------------------------------------------------------------------- expanded-input NN


def _uniform_thresholds(records: Records, n: int, include_zero: bool) -> np.ndarray:
    """rᵢ = i·R/n, i = 0…n−1 (``include_zero``) or i·R/(n+1), i = 1…n; R = max |input|.

    All below R, so every operator moves on the data (one with r ≥ R never would)."""
    span = max(float(np.max(np.abs(x))) for x, _ in records)
    if span <= 0.0:
        raise ValueError("w1: the input never leaves 0, so no operator can be placed")
    return np.arange(n) * (span / n) if include_zero else np.arange(1, n + 1) * (span / (n + 1))


class _NetworkData:
    """Per-record operator outputs and the stacked targets of one network fit."""

    def __init__(self, records: Records, net: ExpandedInputNNHysteresis) -> None:
        self.records = records
        self.phi = [net.operator_outputs(x) for x, _ in records]
        self.y = np.concatenate([y for _, y in records])
        ends = np.cumsum([len(x) for x, _ in records])
        self.bounds = list(zip(np.r_[0, ends[:-1]], ends))
        self.o = np.vstack([np.column_stack([lag(y, i) for i in range(1, net.n + 1)]) if net.n
                            else np.zeros((len(y), 0)) for _, y in records])

    def static(self, net, jacobian: bool, train_u: bool = True):
        if not jacobian:
            return np.concatenate([net.static_part(x, f) for (x, _), f in zip(self.records, self.phi)])
        parts = [net.static_jacobian(x, f, train_u) for (x, _), f in zip(self.records, self.phi)]
        return np.concatenate([p[0] for p in parts]), np.vstack([p[1] for p in parts])

    def per_record_filter(self, den: np.ndarray, values: np.ndarray) -> np.ndarray:
        out = np.empty_like(values)
        for a, b in self.bounds:
            out[a:b] = lfilter([1.0], den, values[a:b], axis=0)
        return out

    def lagged(self, y: np.ndarray, n: int) -> np.ndarray:
        return np.vstack([np.column_stack([lag(y[a:b], i) for i in range(1, n + 1)]) for a, b in self.bounds])


def _c_slice(net: ExpandedInputNNHysteresis) -> slice:
    start = net.n_hidden * 2 * (net.m + 1) + 2 * net.n_hidden
    return slice(start, start + net.n)


def _train_network(net: ExpandedInputNNHysteresis, data: _NetworkData, *, parallel: bool, train_u: bool,
                   **lm) -> tuple[ExpandedInputNNHysteresis, LMResult]:
    """LM on the series-parallel (one-step, O = measured output) or parallel (free-run) error."""
    cs = _c_slice(net)
    n_u = len(net.op_weights)
    keep = np.ones(len(net.vector()), bool)
    if not train_u:
        keep[len(keep) - n_u:] = False
    base = net.vector()

    def full(q):
        p = base.copy()
        p[keep] = q
        return p

    def fun(q, jacobian):
        cand = net.with_vector(full(q))
        c = np.asarray(cand.c)
        if not parallel:
            if not jacobian:
                return data.y - (data.static(cand, False) + data.o @ c)
            f, jac = data.static(cand, True, train_u)
            jac[:, cs] = data.o
            return data.y - (f + data.o @ c), jac[:, keep]
        if net.n and np.any(np.abs(np.roots(np.r_[1.0, -c])) >= 1.0):
            return (np.full(len(data.y), np.inf), None) if jacobian else np.full(len(data.y), np.inf)
        den = np.r_[1.0, -c]
        if not jacobian:
            return data.y - data.per_record_filter(den, data.static(cand, False))
        f, jac = data.static(cand, True, train_u)
        out = data.per_record_filter(den, f)
        if net.n:
            jac[:, cs] = data.lagged(out, net.n)
        return data.y - out, data.per_record_filter(den, jac[:, keep])

    result = levenberg_marquardt(fun, base[keep], **lm)
    return net.with_vector(full(result.p)), result


def _initial_network(records: Records, *, operator: str, m: int, n: int, n_operators: int, n_hidden: int,
                     op_weights: str, seed: int) -> ExpandedInputNNHysteresis:
    """Thresholds, ψ's weights, input scaling, random hidden layer, least-squares output layer."""
    thresholds = _uniform_thresholds(records, n_operators, include_zero=op_weights == "fitted")
    nx = 2 * (m + 1)
    proto = ExpandedInputNNHysteresis(operator, tuple(map(float, thresholds)), (1.0,) * n_operators, m, n,
                                      (0.0,) * nx, (1.0,) * nx, ((0.0,) * nx,) * n_hidden, (0.0,) * n_hidden,
                                      (0.0,) * n_hidden, (0.0,) * n, 0.0)
    data = _NetworkData(records, proto)
    if op_weights == "fitted":  # ψ starts as the least-squares PI model of the target
        u = nnls(np.vstack(data.phi), data.y, maxiter=50 * n_operators)[0]
        if not np.any(u > 0):
            u = np.ones(n_operators)
    else:
        u = np.ones(n_operators)
    proto = ExpandedInputNNHysteresis(operator, proto.thresholds, tuple(map(float, u)), m, n, proto.x_mean,
                                      proto.x_scale, proto.w_hidden, proto.b_hidden, proto.w_out, proto.c, 0.0)
    raw = np.vstack([proto.features(x, f) for (x, _), f in zip(records, data.phi)])
    mean, scale = raw.mean(axis=0), raw.std(axis=0)
    scale[scale <= 0.0] = 1.0
    rng = np.random.default_rng(seed)
    w = rng.normal(0.0, 1.0 / np.sqrt(nx), (n_hidden, nx))
    b = rng.normal(0.0, 0.5, n_hidden)
    hidden = np.tanh(((raw - mean) / scale) @ w.T + b)
    lin = np.linalg.lstsq(np.column_stack([hidden, data.o, np.ones(len(data.y))]), data.y, rcond=None)[0]
    return ExpandedInputNNHysteresis(operator, proto.thresholds, proto.op_weights, m, n, tuple(map(float, mean)),
                                     tuple(map(float, scale)), tuple(tuple(map(float, r)) for r in w),
                                     tuple(map(float, b)), tuple(map(float, lin[:n_hidden])),
                                     tuple(map(float, lin[n_hidden: n_hidden + n])), float(lin[-1]))


def _free_run_mse(net, data: _NetworkData) -> float:
    if not net.stable:
        return float("inf")
    out = np.concatenate([net.simulate(x) for x, _ in data.records])
    e = data.y - out
    return float(e @ e) / len(e)


def _reset_linear_path(net: ExpandedInputNNHysteresis, data: _NetworkData) -> ExpandedInputNNHysteresis:
    """c = 0 and the output layer re-solved by least squares: a stable start for parallel training."""
    p = net.vector()
    p[_c_slice(net)] = 0.0
    zero = net.with_vector(p)
    _, jac = data.static(zero, True, False)
    nh, nx = net.n_hidden, 2 * (net.m + 1)
    hidden = jac[:, nh * nx + nh: nh * nx + 2 * nh]
    lin = np.linalg.lstsq(np.column_stack([hidden, np.ones(len(data.y))]), data.y, rcond=None)[0]
    p[nh * nx + nh: nh * nx + 2 * nh] = lin[:-1]
    p[nh * nx + 2 * nh + net.n] = lin[-1]
    return net.with_vector(p)


def train_expanded_network(records: Records, *, operator: str = "play", m: int = 1, n: int = 2,
                           n_operators: int = 10, n_hidden: int = 12, op_weights: str = "fitted",
                           max_epochs: int = 50, parallel_epochs: int = 5, free_run_ratio: float = 10.0,
                           tol: float = 1e-5, random_state: int = 0) -> tuple[ExpandedInputNNHysteresis, dict]:
    """The whole training of one expanded-input network; returns (model, diagnostics)."""
    net = _initial_network(records, operator=operator, m=m, n=n, n_operators=n_operators, n_hidden=n_hidden,
                           op_weights=op_weights, seed=random_state)
    data = _NetworkData(records, net)
    train_u = op_weights == "fitted"
    net, sp = _train_network(net, data, parallel=False, train_u=train_u, max_epochs=max_epochs, tol=tol)
    info = {"sp_mse": sp.mse_trace[-1], "sp_epochs": sp.n_epochs, "sp_stop": sp.stop_reason,
            "mse_trace": sp.mse_trace, "sp_stable": net.stable, "sp_free_run_mse": _free_run_mse(net, data),
            "parallel_epochs": 0, "parallel_mse_trace": [], "reset_linear_path": False}
    if parallel_epochs and info["sp_free_run_mse"] > free_run_ratio * max(sp.mse_trace[-1], 1e-300):
        if not net.stable or (net.n and np.max(np.abs(np.roots(np.r_[1.0, -np.asarray(net.c)]))) > 0.99):
            net = _reset_linear_path(net, data)
            info["reset_linear_path"] = True
        net, par = _train_network(net, data, parallel=True, train_u=train_u, max_epochs=parallel_epochs, tol=tol)
        info.update(parallel_epochs=par.n_epochs, parallel_mse_trace=par.mse_trace, parallel_stop=par.stop_reason)
    info["free_run_mse"] = _free_run_mse(net, data)
    return net, info


class ExpandedInputNN(_Estimator):
    """Expanded-input-space network Ĥ (XT eq. 24–25) trained by Levenberg–Marquardt.

    Inputs: ŵ1(k), …, ŵ1(k−m); ψ(k), …, ψ(k−m) with ψ a weighted sum of ``n_operators``
    play operators of ŵ1; ŵ2(k−1), …, ŵ2(k−n). The paper's "6 inputs" read as m = 1, n = 2:
    2 + 2 + 2. Hidden layer: ``n_hidden`` tanh units on the first two groups; the third
    enters linearly. Play thresholds rᵢ = i·R/N, i = 0…N−1 (R = max |ŵ1|) when
    ``op_weights="fitted"``, i·R/(N+1), i = 1…N for ``"equal"`` (r = 0 would repeat ŵ1).

    ``op_weights``: ``"equal"`` is the paper's plain sum; ``"fitted"`` (default) starts
    ψ's weights at the non-negative least-squares PI model of ŵ2 and trains them with the
    rest (the network then refines a PI model; better on held-out data here).

    Training: LM on the series-parallel error (O = reconstructed ŵ2, the paper), at most
    ``max_epochs``; then the free run is checked and, if it is unstable or its MSE exceeds
    ``free_run_ratio`` times the series-parallel MSE, up to ``parallel_epochs`` LM epochs on
    the free-run error (gradient through the linear path by filtering the Jacobian with
    1/C(z)); an unstable linear path is first reset to c = 0.

    Learned: ``model_``, ``inverse_model_`` (a network of the same kind with
    backlash-inverse operators trained to map the model's output back to ŵ1, XT §4.1, when
    ``inverse``), ``mse_trace_`` (series-parallel), ``n_epochs_``, ``stop_reason_``,
    ``sp_free_run_mse_``, ``sp_stable_``, ``parallel_mse_trace_``, ``free_run_mse_``,
    ``inverse_info_``, ``fit_seconds_``.
    """

    _limits = {"m": Limit("int", 0, 10), "n": Limit("int", 0, 10), "n_operators": Limit("int", 1, 200),
               "n_hidden": Limit("int", 1, 200), "max_epochs": Limit("int", 0, 10_000),
               "parallel_epochs": Limit("int", 0, 10_000), "free_run_ratio": Limit("real", 1.0),
               "tol": Limit("real", 0.0), "random_state": Limit("int", 0)}
    _choices = {"op_weights": ("fitted", "equal"), "inverse": (True, False)}

    def __init__(self, *, m: int = 1, n: int = 2, n_operators: int = 10, n_hidden: int = 12,
                 op_weights: str = "fitted", max_epochs: int = 50, parallel_epochs: int = 5,
                 free_run_ratio: float = 10.0, tol: float = 1e-5, random_state: int = 0,
                 inverse: bool = True) -> None:
        self.m, self.n, self.n_operators, self.n_hidden = m, n, n_operators, n_hidden
        self.op_weights, self.max_epochs, self.parallel_epochs = op_weights, max_epochs, parallel_epochs
        self.free_run_ratio, self.tol, self.random_state, self.inverse = free_run_ratio, tol, random_state, inverse

    def _network_settings(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in ("m", "n", "n_operators", "n_hidden", "op_weights", "max_epochs",
                                              "parallel_epochs", "free_run_ratio", "tol", "random_state")}

    @_single_blas
    def fit(self, w1, w2) -> "ExpandedInputNN":
        self._validate()
        start = time.perf_counter()
        records = as_records(w1, w2)
        net, info = train_expanded_network(records, operator="play", **self._network_settings())
        self.model_ = replace(net, fitted_on=self._fitted_on(
            records, sp_mse=info["sp_mse"], epochs=info["sp_epochs"], parallel_epochs=info["parallel_epochs"]))
        self.mse_trace_ = info["mse_trace"]
        self.n_epochs_ = info["sp_epochs"]
        self.stop_reason_ = info["sp_stop"]
        self.sp_free_run_mse_ = info["sp_free_run_mse"]
        self.sp_stable_ = info["sp_stable"]
        self.parallel_mse_trace_ = info["parallel_mse_trace"]
        self.parallel_epochs_ = info["parallel_epochs"]
        self.free_run_mse_ = info["free_run_mse"]
        self.info_ = info
        self.fit_seconds_ = time.perf_counter() - start
        if self.inverse:
            self.inverse_model_, self.inverse_info_ = fit_inverse(self.model_, [x for x, _ in records],
                                                                  **self._network_settings())
        self.fit_seconds_ = time.perf_counter() - start
        return self


# --------------------------------------------------------------------------- generalised PI


# |ρ| of a fitted memory at rest: short of ±1, where a play sits on its threshold and the
# records' first rise no longer tells ρ apart from a smaller threshold.
REST_MEMORY_BOUND = 0.95


class GeneralizedPI(_Estimator):
    """Play operators with a static output polynomial: w2 = g(p0·w1 + Σ wᵢ F_rᵢ[w1]).

    g(v) = v + V Σ_{j=1}^{degree−1} cⱼ (v/V)^(j+1), V = max |ŵ2| (``degree = 1`` is a plain
    PI model). For fixed c the model is linear in (p0, w) after g⁻¹: the weights are the
    non-negative least-squares fit of g⁻¹(ŵ2) (p0 ≥ ``min_linear``·the least-squares
    slope, so the PI part stays invertible), and c minimises the output error
    ‖g(Φθ(c)) − ŵ2‖ by ``least_squares`` over the few cⱼ (variable projection), and with
    ``fit_rest_memory`` the plays' memory at rest ρ (|ρ| ≤ :data:`REST_MEMORY_BOUND`,
    :class:`~piezolab.models.hysteresis_models.GeneralizedPIHysteresis`) with them: the
    records start from rest, and a stage whose loading and unloading thresholds differ (an
    asymmetric hysteresis) shows it in every first rise, which plays started at 0 cannot
    follow. Thresholds rᵢ = i·R/(N + 1), i = 1…N, R = max |ŵ1| (so every play moves on the data).

    Learned: ``model_``, ``inverse_model_`` (analytic), ``rms_``, ``nfev_``, ``fit_seconds_``.
    """

    _limits = {"n_operators": Limit("int", 1, 1000), "degree": Limit("int", 1, 7),
               "min_linear": Limit("real", 0.0, 1.0, low_closed=False), "max_nfev": Limit("int", 1),
               "fit_rest_memory": Limit("bool")}
    _choices = {}

    def __init__(self, *, n_operators: int = 12, degree: int = 3, min_linear: float = 1e-3,
                 max_nfev: int = 100, fit_rest_memory: bool = True) -> None:
        self.n_operators, self.degree, self.min_linear, self.max_nfev = n_operators, degree, min_linear, max_nfev
        self.fit_rest_memory = fit_rest_memory

    @_single_blas
    def fit(self, w1, w2) -> "GeneralizedPI":
        self._validate()
        start = time.perf_counter()
        records = as_records(w1, w2)
        thresholds = _uniform_thresholds(records, self.n_operators, include_zero=False)
        x = np.concatenate([r[0] for r in records])
        y = np.concatenate([r[1] for r in records])
        v_scale = max(float(np.max(np.abs(y))), 1e-12)
        p_min = self.min_linear * abs(float(x @ y) / max(float(x @ x), 1e-300))
        n_c = self.degree - 1

        @functools.lru_cache(maxsize=8)
        def plays_at(rho: float) -> np.ndarray:
            return np.vstack([play_from_rest(r[0], thresholds, rho) for r in records])

        def split(params):
            rho = float(params[n_c]) if self.fit_rest_memory else 0.0
            return params[:n_c], rho, plays_at(rho)

        def weights(params):
            c, _, plays = split(params)
            low, high = poly_reach(tuple(c), v_scale)
            if not (low <= y.min() and y.max() <= high):  # g cannot give the data's outputs: reject
                return None
            z = _poly_inverse(y, tuple(c), v_scale) - p_min * x
            if not np.all(np.isfinite(z)):
                return None
            theta = nnls(np.column_stack([x, plays]), z, maxiter=50 * (self.n_operators + 1))[0]
            return theta[0] + p_min, theta[1:]

        def residual(params):
            fitted = weights(params)
            if fitted is None:  # g not invertible on the data: reject
                return np.full(len(y), 1e6)
            c, _, plays = split(params)
            r = _poly_out(fitted[0] * x + plays @ fitted[1], tuple(c), v_scale) - y
            return np.where(np.isfinite(r), r, 1e6)

        nfev = 1
        params = np.zeros(n_c + (1 if self.fit_rest_memory else 0))
        if len(params):
            bound = np.r_[np.full(n_c, np.inf), [REST_MEMORY_BOUND] if self.fit_rest_memory else []]
            sol = least_squares(residual, params, method="trf", x_scale=1.0, max_nfev=self.max_nfev,
                                bounds=(-bound, bound))
            params, nfev = sol.x, sol.nfev
        fitted = weights(params)
        if fitted is None:
            params = np.zeros_like(params)
            fitted = weights(params)
        c, rho, _ = split(params)
        p0, w = fitted
        self.model_ = GeneralizedPIHysteresis(tuple(map(float, thresholds)), tuple(map(float, w)), float(p0),
                                              tuple(map(float, c)), v_scale, self._fitted_on(records), rho)
        e = self.model_.simulate(x) if len(records) == 1 else np.concatenate(
            [self.model_.simulate(r[0]) for r in records])
        self.rms_ = float(np.sqrt(np.mean((e - y) ** 2)))
        self.nfev_ = int(nfev)
        self.monotone_ = self.model_.check_monotone(float(np.max(self.model_.pi_output(x))) * 1.2)
        self.inverse_model_ = self.model_.inverse()
        self.fit_seconds_ = time.perf_counter() - start
        return self


# --------------------------------------------------------------------------- Bouc–Wen


class BoucWenFit(_Estimator):
    """Rate-independent Bouc–Wen Ĥ: w2 = d·w1 − h (PLANT.md) by nonlinear least squares.

    Parameters (d, α, β, γ): the scale is d (h is proportional to d, and a scale of the
    input is absorbed by β, γ). The residual is the path error H[ŵ1] − ŵ2 over all
    records; ``least_squares`` (trust region) from ``n_starts`` scale-aware starting points,
    keeping the best. ``normalise=True`` fixes d = 1/(1 − α) (slope 1 at the origin).

    Learned: ``model_``, ``inverse_model_`` (exact), ``params_``, ``rms_``, ``nfev_``,
    ``fit_seconds_``.
    """

    _limits = {"n_starts": Limit("int", 1, 20), "max_nfev": Limit("int", 1)}
    _choices = {"normalise": (True, False)}

    def __init__(self, *, normalise: bool = False, n_starts: int = 3, max_nfev: int = 200) -> None:
        self.normalise, self.n_starts, self.max_nfev = normalise, n_starts, max_nfev

    @_single_blas
    def fit(self, w1, w2) -> "BoucWenFit":
        self._validate()
        start = time.perf_counter()
        records = as_records(w1, w2)
        y = np.concatenate([r[1] for r in records])
        x = np.concatenate([r[0] for r in records])
        span = max(float(np.max(np.abs(x))), 1e-12)
        slope = float(x @ y) / max(float(x @ x), 1e-300)

        def model(p):
            if self.normalise:
                return BoucWenHysteresis(float(1.0 / (1.0 - p[0])), float(p[0]), float(p[1]), float(p[2]))
            return BoucWenHysteresis(*map(float, p))

        def residual(p):
            h = model(p)
            r = np.concatenate([h.simulate(a) - b for a, b in records])
            return np.where(np.isfinite(r), r, 1e6)

        starts = [(0.3, 3.0, 1.0), (0.3, 3.0, -1.0), (0.5, 1.0, 0.5), (0.2, 6.0, 2.0), (0.6, 2.0, -0.5)]
        best, nfev = None, 0
        for alpha, beta, gamma in starts[: self.n_starts]:
            p0 = [alpha, beta / span, gamma / span]
            if not self.normalise:
                # d from the record's mean slope; a reconstruction that falls against ŵ1 (slope ≤ 0,
                # seen on play-type stages) would start d outside its bound d ≥ 0: start it at the
                # magnitude of the slope instead (at least a small positive scale).
                p0 = [max(abs(slope), 1e-3) / (1.0 - alpha) * 0.9, *p0]
            lower = [-10.0, -np.inf, -np.inf] if self.normalise else [0.0, -10.0, -np.inf, -np.inf]
            upper = [0.99, np.inf, np.inf] if self.normalise else [np.inf, 0.99, np.inf, np.inf]
            p0 = np.clip(p0, np.nextafter(np.asarray(lower, float), np.inf),
                         np.nextafter(np.asarray(upper, float), -np.inf))
            sol = least_squares(residual, p0, bounds=(lower, upper), method="trf", x_scale="jac",
                                max_nfev=self.max_nfev)
            nfev += sol.nfev
            if best is None or sol.cost < best.cost:
                best = sol
        self.model_ = replace(model(best.x), fitted_on=self._fitted_on(records))
        self.params_ = {"d": self.model_.d, "alpha": self.model_.alpha, "beta": self.model_.beta,
                        "gamma": self.model_.gamma}
        self.rms_ = float(np.sqrt(2.0 * best.cost / len(y)))
        self.nfev_ = int(nfev)
        self.inverse_model_ = self.model_.inverse()
        self.fit_seconds_ = time.perf_counter() - start
        return self


# --------------------------------------------------------------------------- discretised Preisach


def preisach_grid(records: Records, n_levels: int) -> tuple[np.ndarray, float]:
    """(levels, width) of a grid of ``n_levels`` cells over the inputs' range [min, max]
    (0 included: every record starts at rest), width = one cell: the data chooses it."""
    lo = min(0.0, min(float(np.min(x)) for x, _ in records))
    hi = max(float(np.max(x)) for x, _ in records)
    if not hi > lo:
        raise ValueError("w1: the input does not move, so no Preisach grid can be laid over it")
    width = (hi - lo) / n_levels
    return lo + width * np.arange(n_levels), width


def nonnegative_ridge(design: np.ndarray, target: np.ndarray, ridge: float, free: int = 0) -> np.ndarray:
    """argmin ‖design·θ − target‖² + ridge·‖S θ‖², θ ≥ 0 except the first ``free`` entries, with S
    the columns' norms (so ``ridge`` is relative: 1e-6 moves a well-excited weight by ~1e-6 of
    itself and pulls a weight the data never excite to 0), through the normal equations (the
    n × m design is reduced to m × m once; m is a few hundred, n ~10⁴)."""
    scale = np.maximum(np.sqrt(np.sum(design * design, axis=0)), 1e-300)
    gram = (design.T @ design) / np.outer(scale, scale)
    rhs = (design.T @ target) / scale
    if free:  # a free-sign entry as the difference of two non-negative ones
        gram = np.block([[gram, -gram[:, :free]], [-gram[:free, :], gram[:free, :free]]])
        rhs = np.r_[rhs, -rhs[:free]]
    gram[np.diag_indices_from(gram)] += ridge + 1e-12 * max(float(np.trace(gram)), 1e-300)
    r = np.linalg.cholesky(gram).T
    theta = nnls(r, np.linalg.solve(r.T, rhs), maxiter=50 * len(rhs))[0]
    if free:
        theta = np.r_[theta[:free] - theta[-free:], theta[free:-free]]
    return theta / scale


class DiscretePreisach(_Estimator):
    """A discretised Preisach operator (:class:`~piezolab.models.hysteresis_models.PreisachHysteresis`).

    The grid is ``n_levels`` cells over the range of ŵ1 in the records (so the data, not a
    stage, set it), giving n(n+1)/2 hysterons; the output is linear in their weights, which
    are the non-negative least-squares fit of ŵ2 with a relative ridge (:func:`nonnegative_ridge`:
    the weights of cells the records never switch would otherwise be arbitrary, and a
    validation input that switches them would see it). p0 ≥ ``min_linear``·the least-squares
    slope keeps the operator strictly increasing, so its inverse is exact.

    Learned: ``model_``, ``inverse_model_`` (exact), ``rms_``, ``fit_seconds_``.
    """

    _limits = {"n_levels": Limit("int", 1, 64), "ridge": Limit("real", 0.0),
               "min_linear": Limit("real", 0.0, 1.0, low_closed=False)}
    _choices = {}

    def __init__(self, *, n_levels: int = 16, ridge: float = 1e-6, min_linear: float = 1e-3) -> None:
        self.n_levels, self.ridge, self.min_linear = n_levels, ridge, min_linear

    @_single_blas
    def fit(self, w1, w2) -> "DiscretePreisach":
        self._validate()
        start = time.perf_counter()
        records = as_records(w1, w2)
        levels, width = preisach_grid(records, self.n_levels)
        x = np.concatenate([r[0] for r in records])
        y = np.concatenate([r[1] for r in records])
        states = np.vstack([kp_hysterons(r[0], levels, width) for r in records])
        p_min = self.min_linear * abs(float(x @ y) / max(float(x @ x), 1e-300))
        theta = nonnegative_ridge(np.column_stack([x, states]), y - p_min * x, self.ridge)
        self.model_ = PreisachHysteresis(tuple(map(float, levels)), float(width), tuple(map(float, theta[1:])),
                                         float(theta[0] + p_min), self._fitted_on(records))
        e = np.concatenate([self.model_.simulate(r[0]) - r[1] for r in records])
        self.rms_ = float(np.sqrt(np.mean(e * e)))
        self.inverse_model_ = self.model_.inverse()
        self.fit_seconds_ = time.perf_counter() - start
        return self


# --------------------------------------------------------------------------- inverses


@_single_blas
def fit_inverse(model, w1_records: Sequence[np.ndarray], **network_settings):
    """H⁻¹ for a fitted forward model (XT §4.1); returns (inverse model, diagnostics).

    Bouc–Wen and generalised PI: analytic (``model.inverse()``). Network: a second
    expanded-input network, operator Ψ⁻¹ = weighted backlash inverses of v2, O = v1 history,
    trained like the forward one on pairs (v2, v1) = (Ĥ[ŵ1], ŵ1) along the identification
    ŵ1 paths: the model's own noise-free output, because the backlash inverse jumps by 2r
    at every change of direction and would chatter on the noisy reconstructed ŵ2.
    """
    if hasattr(model, "inverse"):
        return model.inverse(), {}
    if not isinstance(model, ExpandedInputNNHysteresis):
        raise TypeError(f"fit_inverse: no inverse for {type(model).__name__}")
    pairs = [(model.simulate(x), np.asarray(x, dtype=np.float64)) for x in w1_records]
    start = time.perf_counter()
    inverse, info = train_expanded_network(pairs, operator="backlash_inverse", **network_settings)
    info["fit_seconds"] = time.perf_counter() - start
    return inverse, info
