"""The setup-file loader raises nothing but our one-line errors, whatever the file holds."""

from __future__ import annotations

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handcli.devices.setup import load_setup
from handcli.errors import HandcliError

KEYS = ["hand", "port", "baud", "camera", "intrinsics", "calibration", "extrinsics",
        "pom_tag", "palm_tag", "safe_state", "id", "size", "bogus"]
leaf = st.one_of(st.none(), st.booleans(), st.integers(min_value=-10**30, max_value=10**30),
                 st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20))
tree = st.recursive(leaf, lambda c: st.one_of(st.lists(c, max_size=4),
                                              st.dictionaries(st.sampled_from(KEYS), c,
                                                              max_size=5)), max_leaves=12)
PROPS = dict(derandomize=True, deadline=None, database=None, max_examples=150,
             suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def _check(path) -> None:
    try:
        load_setup(path)
    except HandcliError as exc:
        assert "\n" not in str(exc)


@settings(**PROPS)
@given(data=st.binary(max_size=200))
def test_random_bytes(tmp_path, data):
    p = tmp_path / "handcli.yaml"
    p.write_bytes(data)
    _check(p)


@settings(**PROPS)
@given(doc=st.dictionaries(st.sampled_from(KEYS), tree, max_size=8))
def test_random_structures(tmp_path, doc):
    p = tmp_path / "handcli.yaml"
    p.write_text(yaml.safe_dump(doc), encoding="utf-8")
    _check(p)


def test_huge_integer_and_deep_nesting(tmp_path):
    p = tmp_path / "handcli.yaml"
    p.write_text("baud: 1" + "1" * 5000 + "\n", encoding="utf-8")
    _check(p)
    p.write_text("hand: " + "[" * 5000 + "]" * 5000 + "\n", encoding="utf-8")
    _check(p)
