from dataclasses import dataclass, field
from enum import StrEnum

import pytest

from pmpc_offboard.config import dataclass_from_dict, load_toml
from pmpc_offboard.errors import ConfigError


class Color(StrEnum):
    RED = "red"
    BLUE = "blue"


@dataclass(frozen=True)
class Inner:
    horizon: int = 20
    weights: tuple[float, ...] = (1.0, 2.0)

    def __post_init__(self):
        if self.horizon <= 0:
            raise ConfigError(f"horizon must be > 0, got {self.horizon}")


@dataclass(frozen=True)
class Outer:
    rate_hz: float = 50.0
    color: Color = Color.RED
    inner: Inner = field(default_factory=Inner)
    name: str | None = None


def test_nested_tables_build_typed_dataclasses(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('rate_hz = 100\ncolor = "blue"\n[inner]\nhorizon = 10\nweights = [3, 4.5]\n')
    cfg = dataclass_from_dict(Outer, load_toml(p))
    assert cfg == Outer(rate_hz=100.0, color=Color.BLUE, inner=Inner(10, (3.0, 4.5)))


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"rate": 1}, "unknown key"),
        ({"rate_hz": "fast"}, "rate_hz: expected a number"),
        ({"color": "green"}, "color: 'green' is not one of red, blue"),
        ({"inner": {"horizon": -1}}, "inner: horizon must be > 0"),
        ({"inner": {"horizon": 1.5}}, "inner.horizon: expected an integer"),
    ],
)
def test_bad_values_name_the_key(doc, message):
    with pytest.raises(ConfigError, match=message):
        dataclass_from_dict(Outer, doc)


def test_missing_and_invalid_files_give_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_toml(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("x = = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_toml(bad)
