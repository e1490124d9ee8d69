"""The generic estimator suite: every hysteresis family and every method of the one registry.

Each family: not fitted → NotFittedError; a bad setting → ValueError naming it; ``fit`` returns
the estimator; deterministic; its model's JSON round trip simulates bit for bit; and it fits a
zoo member of *another* class (true intermediate signals of the plant, the paper's sweep plus
the pulse sweep to fit on, the member's own validation signal to score) to a stated tolerance.
Each method: an unknown option is refused by name; the identified model's JSON round trip
simulates bit for bit; the sandwich writes its structure choice into the model's provenance.
"""

from __future__ import annotations

import numpy as np
import pytest

from piezolab.datasets import make_dataset
from piezolab.identify import registry
from piezolab.identify._settings import NotFittedError
from piezolab.identify.procedure import identify
from piezolab.identify.step2 import identification_signals
from piezolab.models import model_from_json
from piezolab.plants import make_plant
from piezolab.signals import design

FS = 30000.0

# family -> (a zoo member of another class, the RMS tolerance as a share of the validation span)
OTHER_CLASS = {"gpi": ("zoo-preisach", 0.015), "bw": ("zoo-duhem", 0.005), "nn": ("zoo-pi-sym", 0.015),
               "preisach": ("zoo-duhem", 0.012)}  # preisach measured 0.81 % there
# a setting each family must refuse, by name
BAD_SETTING = {"gpi": ("n_operators", 0), "bw": ("n_starts", 0), "nn": ("n_hidden", 0), "preisach": ("n_levels", 0)}


def _intermediate(plant: str, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    columns = make_plant(plant, seed=0).run(np.column_stack([u, np.zeros_like(u)])).columns
    return columns["x.drive"], columns["x.hysteresis"]


def _estimator(name: str, **settings):
    return registry.FAMILIES[name](**({"inverse": False} if name == "nn" else {}), **settings)


@pytest.fixture(scope="module")
def signals():
    commands = identification_signals(FS)
    return [commands["swept_sine"], commands["pulse_sweep"]], design("xt_validation", {"seed": 5}, FS).samples


def test_registry_is_the_one_list():
    from services.ident.messages import FAMILIES as rest_families
    from backend.runs.schemas import METHODS as run_methods
    from piezolab.identify.procedure import METHODS as procedure_methods
    from piezolab.identify.step2 import FAMILIES as step2_families
    from services.ident.messages import Method

    assert set(procedure_methods) == set(registry.METHOD_NAMES) == set(Method.__args__)
    assert step2_families is registry.FAMILIES
    assert tuple(rest_families) == ("auto", *registry.FAMILY_NAMES)
    assert set(run_methods) <= set(registry.METHOD_NAMES)
    described = registry.describe()
    assert set(described["families"]) == set(registry.FAMILY_NAMES)
    assert all(entry["settings"] for entry in described["families"].values())


@pytest.mark.parametrize("name", registry.FAMILY_NAMES)
def test_family_not_fitted_and_bad_setting(name):
    with pytest.raises(NotFittedError):
        _estimator(name).simulate(np.linspace(0.0, 1.0, 50))
    field, value = BAD_SETTING[name]
    with pytest.raises(ValueError, match=field):
        _estimator(name, **{field: value}).fit(np.linspace(0.0, 1.0, 50), np.linspace(0.0, 1.0, 50))


@pytest.mark.parametrize("name", registry.FAMILY_NAMES)
def test_family_fits_another_class_deterministically_and_round_trips(name, signals):
    fit_on, validation = signals
    plant, share = OTHER_CLASS[name]
    records = [_intermediate(plant, u) for u in fit_on]
    w1v, w2v = _intermediate(plant, validation)
    estimator = _estimator(name)
    assert estimator.fit([a for a, _ in records], [b for _, b in records]) is estimator
    again = _estimator(name).fit([a for a, _ in records], [b for _, b in records])
    out = estimator.model_.simulate(w1v)
    np.testing.assert_array_equal(out, again.model_.simulate(w1v))  # deterministic
    np.testing.assert_array_equal(out, model_from_json(estimator.model_.to_json()).simulate(w1v))
    rms = float(np.sqrt(np.mean((out - w2v) ** 2)))
    span = float(np.ptp(w2v))
    print(f"{name} on {plant}: RMS {rms:.4f} µm of a {span:.1f} µm span ({rms / span:.2%}; allowed {share:.1%})")
    assert rms <= share * span


@pytest.fixture(scope="module")
def zoo_records():
    """One zoo member's records (asymmetric PI stage, 1 sample of delay, a 5.5 µm offset)."""
    commands = identification_signals(FS)
    out = {}
    for seed, name in enumerate(("degenerated", "swept_sine", "pulse_sweep", "heldout")):
        u = commands[name]
        columns = make_plant("zoo-pi-asym", seed=seed).run(np.column_stack([u, np.zeros_like(u)])).columns
        out[name] = make_dataset(columns["x.applied"], columns["x.measured"], FS, name=name)
    return out


@pytest.mark.parametrize("method", [m for m in registry.METHOD_NAMES if m != "second_order"])
def test_method_round_trips_and_refuses_unknown_options(method, zoo_records):
    r = zoo_records
    kwargs = dict(degenerate=r["degenerated"], sweep=r["swept_sine"], heldout=r["heldout"], extra=[r["pulse_sweep"]])
    with pytest.raises(ValueError, match="bogus"):
        identify(method, **kwargs, options={"bogus": 1})
    options = {"family": "bw"} if registry.METHODS[method]["options"] else {}
    result = identify(method, **kwargs, options=options)
    u = r["heldout"].u
    np.testing.assert_array_equal(result.model.simulate(u), model_from_json(result.model.to_json()).simulate(u))
    if method.startswith(("sandwich", "hammerstein")):
        selection = result.model.fitted_on["procedure"]["selection"]
        assert selection["structure"] is not None and selection["structures"]
        assert any(entry["chosen"] for entry in selection["structures"])
        # the sensor offset (5.5 µm on this member) is estimated, not assumed 0: within 15 % of the
        # rest reading (the Bouc–Wen family misfits this asymmetric-PI stage, and its offset
        # takes a share of that: 0.56–0.58 µm off with the 20-pulse sweep)
        rest = float(np.mean(r["heldout"].y[:1]))
        assert abs(result.model.offset - rest) < 0.15 * abs(rest)


@pytest.mark.parametrize("options", [{"\ud8cc\ude9c": 1}, {"family_settings": {"gpi": {"\ud8cc": 1}}},
                                     {"refine_epochs": {"bw": "\udc00"}}, {"structure": {"\ud800": 1}}])
def test_option_errors_echo_a_requests_keys_in_text_that_encodes(options):
    """A JSON key may hold a lone surrogate; the 422 that names it must still encode as UTF-8
    (the API fuzzer found a 500 there)."""
    from piezolab.identify.procedure import check_options

    with pytest.raises(ValueError) as error:
        check_options("sandwich", options)
    str(error.value).encode("utf-8")
    assert str(error.value).startswith("options")
