"""The TOML loader's checks, on small dataclasses of the same shape as the stages' parameters."""

from dataclasses import dataclass

import pytest

from pipeline.config import ConfigError, IntentParams, from_plain, section_to_toml, to_plain


@dataclass(frozen=True)
class Band:
    name: str
    hue_deg: tuple[float, float]
    min_sat: float = 0.5


@dataclass(frozen=True)
class Params:
    rest_speed_mps: float = 0.05
    move_speed_mps: float = 0.1
    window_frames: int = 3
    enabled: bool = True
    counts: dict[str, int] | None = None
    bands: tuple[Band, ...] = (Band("red", (350.0, 10.0)), Band("blue", (220.0, 250.0)))

    def __post_init__(self):
        if not self.rest_speed_mps < self.move_speed_mps:
            raise ConfigError("rest_speed_mps must be < move_speed_mps")


def test_round_trip_through_toml():
    import tomllib

    params = Params(window_frames=5, counts={"red": 3})
    text = section_to_toml("push", params)
    back = from_plain(Params, tomllib.loads(text)["push"], "push")
    assert back == params


@pytest.mark.parametrize(
    "data, message",
    [
        ({"rest_speed": 0.1}, "unknown key push.rest_speed"),
        ({"move_speed_mps": "fast"}, "push.move_speed_mps must be a number"),
        ({"window_frames": 2.5}, "push.window_frames must be an integer"),
        ({"enabled": 1}, "push.enabled must be true or false"),
        ({"rest_speed_mps": 0.2, "move_speed_mps": 0.1}, "rest_speed_mps must be < move_speed_mps"),
        ({"bands": [{"name": "red", "hue_deg": [1.0]}]}, r"push.bands\[0\].hue_deg must have 2 elements"),
        ({"bands": [{"name": "red", "hue_deg": [1.0, 2.0], "hue": 3}]}, r"unknown key push.bands\[0\].hue"),
        ({"counts": {"red": "x"}}, "push.counts.red must be an integer"),
        ({"move_speed_mps": float("inf")}, "must be finite"),
        ({"bands": [{"name": "red"}]}, r"missing key push.bands\[0\].hue_deg"),
    ],
)
def test_bad_values_name_the_key(data, message):
    with pytest.raises(ConfigError, match=message):
        from_plain(Params, data, "push")


def test_intent_params_validated():
    with pytest.raises(ConfigError, match="online_method"):
        IntentParams(online_method="smooth")
    with pytest.raises(ConfigError, match="hold_after_completion"):
        IntentParams(hold_after_completion="yes")
    assert to_plain(IntentParams()) == {"online_method": "filter", "hold_after_completion": True}
