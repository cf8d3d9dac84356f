"""Property-based fuzz of spec parsing (hypothesis): whatever JSON arrives over the network, the
kind's validation ends in a typed spec or a `SpecError` naming a field, never another exception
(which the service would report as `internal`, and which a hostile client could use to probe).

Inputs: every catalog spec with one part of its JSON tree replaced by an arbitrary JSON value
(numbers of any size, NaN and infinities as Python hands them in, strings, deep lists and
objects), a field deleted, or an unknown field added; and arbitrary objects under each kind's
name. The request parser (`service.protocol.load_json_body`) gets arbitrary bytes and must end in
a JSON value or `bad_request`. Each property runs a fixed number of examples (`EXAMPLES`), with
no deadline (the machine's speed decides nothing here).
"""
from __future__ import annotations

import copy
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from problems import catalog
from service import protocol
from service.protocol import RequestLimits, ServiceError
from synth import kinds, pipeline
from synth.errors import SpecError

EXAMPLES = 150
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.filter_too_much])

numbers = st.one_of(st.integers(), st.integers(min_value=-(10 ** 400), max_value=10 ** 400),
                    st.floats(allow_nan=True, allow_infinity=True), st.just(0), st.just(-1), st.just(1e308))
scalars = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=12),
                    st.sampled_from(["", "case57", "/etc/passwd", "../x.m", "hinf-state-feedback"]))
json_values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=8), inner, max_size=5)), max_leaves=30)

SPECS = {name: catalog.resolve(name)[1] for name in catalog.names()}


def paths(value, prefix=()):
    """Every path into a JSON tree (keys and list indices), the root included."""
    yield prefix
    if isinstance(value, dict):
        for key, child in value.items():
            yield from paths(child, (*prefix, key))
    elif isinstance(value, list):
        for index, child in enumerate(value[:6]):   # the first rows of a matrix are enough
            yield from paths(child, (*prefix, index))


def replaced(tree, path, new):
    if not path:
        return new
    out = copy.deepcopy(tree)
    node = out
    for step in path[:-1]:
        node = node[step]
    node[path[-1]] = new
    return out


def deleted(tree, path):
    out = copy.deepcopy(tree)
    node = out
    for step in path[:-1]:
        node = node[step]
    if isinstance(node, dict):
        node.pop(path[-1], None)
    elif isinstance(node, list) and node:
        node.pop(path[-1])
    return out


@st.composite
def mutated_specs(draw):
    name = draw(st.sampled_from(sorted(SPECS)))
    spec = SPECS[name]
    all_paths = list(paths(spec))
    path = draw(st.sampled_from(all_paths))
    action = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
    if action == "replace":
        return replaced(spec, path, draw(json_values))
    if action == "delete" and path:
        return deleted(spec, path)
    out = copy.deepcopy(spec)
    out[draw(st.text(min_size=1, max_size=8))] = draw(json_values)
    return out


EXTREMES = st.sampled_from([10 ** 400, -(10 ** 400), 2 ** 1024, float("nan"), float("inf"), -float("inf"),
                            1e308, -1e308, 5e-324, 0, -0.0, 10 ** 18, True, None, "1", [], {}, [[]], [[1e308]]])


def leaf_paths(value, prefix=()):
    """Paths to the numbers and strings of a JSON tree (where a kind converts values)."""
    if isinstance(value, dict):
        for key, child in value.items():
            yield from leaf_paths(child, (*prefix, key))
    elif isinstance(value, list):
        for index, child in enumerate(value[:6]):
            yield from leaf_paths(child, (*prefix, index))
    else:
        yield prefix


@st.composite
def leaf_mutated_specs(draw):
    """A catalog spec with one number (or string) replaced by an extreme value."""
    spec = SPECS[draw(st.sampled_from(sorted(SPECS)))]
    path = draw(st.sampled_from(list(leaf_paths(spec))))
    return replaced(spec, path, draw(st.one_of(EXTREMES, scalars)))


def only_spec_error(raw) -> None:
    try:
        pipeline.normalise(raw, allow_local_files=False)
    except SpecError as exc:
        assert isinstance(exc.field, str) and exc.field, exc
    # anything else propagates and fails the property


@FUZZ
@given(mutated_specs())
def test_a_mutated_catalog_spec_is_a_spec_or_a_spec_error(raw):
    only_spec_error(raw)


@FUZZ
@given(leaf_mutated_specs())
def test_an_extreme_number_anywhere_in_a_catalog_spec_is_a_spec_or_a_spec_error(raw):
    only_spec_error(raw)


@pytest.mark.parametrize("name", sorted(SPECS))
def test_an_extreme_number_in_each_field_of_each_catalog_spec_is_a_spec_error(name):
    """Not random: every top-level field of every catalog spec, each extreme value."""
    spec = SPECS[name]
    for key in spec:
        for value in (10 ** 400, -(10 ** 400), [[10 ** 400]], float("nan"), [[float("inf")]], "x", None, {}):
            if key == "kind":
                continue
            only_spec_error({**spec, key: value})


@FUZZ
@given(st.sampled_from(kinds.names()), st.dictionaries(st.text(max_size=10), json_values, max_size=8))
def test_an_arbitrary_object_under_a_kinds_name_is_a_spec_or_a_spec_error(kind, body):
    only_spec_error({**body, "kind": kind})


@FUZZ
@given(json_values)
def test_any_json_value_is_a_spec_or_a_spec_error(value):
    only_spec_error(value)


@FUZZ
@given(st.one_of(st.binary(max_size=200), json_values.map(lambda v: repr(v).encode()),
                 st.integers(min_value=1, max_value=5000).map(lambda n: b"[" * n + b"]" * n),
                 st.integers(min_value=19, max_value=6000).map(lambda n: b'{"a": ' + b"7" * n + b"}")))
def test_the_request_parser_ends_in_json_or_bad_request(payload):
    try:
        body = protocol.load_json_body(payload, RequestLimits())
    except ServiceError as exc:
        assert exc.error == "bad_request" and exc.extra["field"] == "payload"
        return
    assert protocol.json_depth(body, 64) <= RequestLimits().max_json_depth
    if isinstance(body, dict) and isinstance(body.get("a"), float):
        assert not math.isnan(body["a"])


def test_the_fuzz_reaches_every_kind():
    """The mutated specs come from every kind's catalog problems (so no kind goes unfuzzed)."""
    assert {spec["kind"] for spec in SPECS.values()} == set(kinds.names())



# ----------------------------------------------------------------------------------------------
# the size limits: each kind refuses a problem too large at parse time, naming the field and
# the limit (a solve of such a problem would grow a solver process beyond any memory limit)
# ----------------------------------------------------------------------------------------------
def _eye(n: int) -> list[list[float]]:
    return [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]


def _ts_rules(n: int, count: int) -> list[dict]:
    return [{"A": _eye(n), "B": [[1.0]] * n, "C": [[1.0] + [0.0] * (n - 1)]} for _ in range(count)]


# what is made too large: (catalog spec, its edit, the field named, the limit said)
OVERSIZED = {
    "riccati states": ("hinf-sf-4state", lambda r: r.update(A=_eye(81)), "A", "limit of 80"),
    "riccati channels": ("hinf-sf-4state", lambda r: r.update(B1=[[0.0] * 81 for _ in r["A"]]), "B1",
                         "limit of 80"),
    "output feedback states": ("hinf-ofb-2mass", lambda r: r.update(A=_eye(61)), "A", "limit of 60"),
    "output feedback channels": ("hinf-ofb-2mass", lambda r: r.update(
        C2=[[0.0] * len(r["A"])] * 61, D21=[[0.0] * len(r["B1"][0])] * 61, D22=[[0.0] * len(r["B2"][0])] * 61), "C2",
                                 "limit of 60"),
    "robot links": ("zasadzinski-2dof", lambda r: r.update(n_links=21), "n_links", "20"),
    "T-S premises": ("zerar-ts-case1", lambda r: r["model"].update(premises=r["model"]["premises"] * 5),
                     "model.premises", "limit of 4"),
    "T-S states": ("zerar-ts-case1", lambda r: r["model"].update(rules=_ts_rules(31, 2)), "model.rules[0].A",
                   "limit of 30"),
    "T-S PDC states": ("zerar-pdc-hinf", lambda r: r["model"].update(rules=_ts_rules(31, 2)),
                       "model.rules[0].A", "limit of 30"),
    "placement devices": ("lakdja-ieee57-tcsc", lambda r: r.update(devices=11), "devices", "10"),
    "NCS states": ("tahoun-ncs-dropout", lambda r: r.update(A=_eye(7), b=[[0.0]] * 7), "A", "at most 6 states"),
    "MATI cases": ("tolic-pursuit-mati", lambda r: r.update(w1_rad_s=[0.0] * 9), "w1_rad_s", "at most 8 cases"),
    "QRL qubits": ("chen-qrl-5qubit", lambda r: r.update(n_qubits=9), "n_qubits", "<= 8"),
    "QRL transitions": ("chen-qrl-5qubit", lambda r: r.update(transitions=r["transitions"] * 40), "transitions",
                        "limit of 1024"),
    "dual-arm operating set": ("he-baxter-dual-arm", lambda r: r.update(
        operating_configurations_rad=r["operating_configurations_rad"] * 21), "operating_configurations_rad",
        "at most 2000"),
    # the arm kinds' size is their arm's, and over the network only shipped arms are accepted
    "FL-DOB arm": ("merabet-2link", lambda r: r.update(arm="/tmp/huge.urdf"), "arm", "only shipped arms"),
    "AFSMC arm": ("puma560-afsmc", lambda r: r.update(arm="/tmp/huge.urdf"), "arm", "only shipped arms"),
}


@pytest.mark.parametrize("case", sorted(OVERSIZED))
def test_each_kind_refuses_a_problem_beyond_its_size_limit_naming_the_field(case):
    name, edit, field, limit = OVERSIZED[case]
    raw = copy.deepcopy(SPECS[name])
    pipeline.normalise(copy.deepcopy(raw), allow_local_files=False)     # the spec itself is fine
    edit(raw)
    with pytest.raises(SpecError) as info:
        pipeline.normalise(raw, allow_local_files=False)
    assert info.value.field == field and limit in info.value.reason, info.value


def test_the_size_limits_cover_every_kind():
    assert {SPECS[name]["kind"] for name, *_ in OVERSIZED.values()} == set(kinds.KINDS)
