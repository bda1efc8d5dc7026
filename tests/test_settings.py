"""``--set NAME=VALUE`` parsing shared by the CLI and the benchmarks."""

import pytest

from recede._settings import parse_settings


def test_values_read_as_json_else_text():
    assert parse_settings(["lr=1e-3", "explore=false", "execute=sample", "seed_steps=null", "steps=20000"]) == {
        "lr": 1e-3, "explore": False, "execute": "sample", "seed_steps": None, "steps": 20000}
    assert parse_settings(["name=a=b"]) == {"name": "a=b"}  # only the first '=' splits
    assert parse_settings(["lr=1e-3", "lr=3e-4"]) == {"lr": 3e-4}  # the last one wins


@pytest.mark.parametrize("pair", ["lr", "=1e-3", " =3"])
def test_a_bad_pair_names_the_option(pair):
    with pytest.raises(ValueError, match=r"--set expects NAME=VALUE"):
        parse_settings([pair])
    with pytest.raises(ValueError, match=r"--option expects"):
        parse_settings([pair], option="--option")
