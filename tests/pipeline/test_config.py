"""The real stages' configuration through the TOML loader: values a user could mistype are refused
with one message naming the key, and the values at the edge of the allowed ranges load."""

from __future__ import annotations

import tomllib

import pytest

from pipeline.config import ConfigError, config_from_dict

RED_ONLY = '[[detection.colors]]\nname = "red"\n'

# (TOML, words the message holds) for values the loader must refuse
REFUSED = {
    "unknown counted colour": ("[tracking]\ncounts_per_color = { purple = 2 }", ["tracking.counts_per_color.purple",
                                                                                "red, green, blue"]),
    "counted colour of the defaults, not of this file's colours": (
        RED_ONLY + 'hue_ranges_deg = [[345.0, 15.0]]\n[tracking]\ncounts_per_color = { blue = 2 }',
        ["tracking.counts_per_color.blue", "the colours are red)"],
    ),
    "rest of a lifetime": ("[push]\nmin_rest_s = 1e300", ["push.min_rest_s", "60 s"]),
    "smoothing over minutes": ("[push]\nspeed_window_s = 1000", ["push.speed_window_s", "60 s"]),
    "counts learned for a day": ("[tracking]\ninit_s = 100000", ["tracking.init_s", "600 s"]),
    "hidden for an hour and still at rest": ("[push]\nhidden_rest_max_s = 3600", ["push.hidden_rest_max_s", "60 s"]),
    "a candidate confirmed after a day": ("[tracking]\ncandidate_confirm_s = 86400\nextra_confirm_s = 86400",
                                          ["tracking.extra_confirm_s", "600 s"]),
    "a candidate confirmed after ten minutes": ("[tracking]\ncandidate_confirm_s = 600",
                                                ["tracking.candidate_confirm_s", "60 s"]),
    "a candidate kept while unseen for an hour": ("[tracking]\ncandidate_max_gap_s = 3600",
                                                  ["tracking.candidate_max_gap_s", "60 s"]),
    "at rest after an hour": ("[tracking]\nhold_still_s = 3600", ["tracking.hold_still_s", "60 s"]),
    "a hold released after an hour": ("[tracking]\nhold_release_s = 3600", ["tracking.hold_release_s", "60 s"]),
    "zero-width hue range": (RED_ONLY + "hue_ranges_deg = [[10.0, 10.0]]", ["colors[red].hue_ranges_deg", "no hue"]),
    "zero-width range wrapping at 360": (RED_ONLY + "hue_ranges_deg = [[360.0, 0.0]]", ["no hue"]),
    "range between two OpenCV hue steps": (RED_ONLY + "hue_ranges_deg = [[10.5, 11.0]]", ["no hue"]),
    "a key above every section": ("min_rest_s = 2\n[push]\nmove_dist_m = 0.05", ["min_rest_s", "outside any section",
                                                                                   "[push]"]),
    "a number given as a boolean, in TOML's words": ("[push]\nmin_rest_s = true", ["push.min_rest_s",
                                                                                 "number, got true"]),
    "a number too large to hold": ("[push]\nmin_rest_s = 1e400", ["push.min_rest_s", "finite, got inf", "1e400"]),
    "a number given as a string": ('[push]\nmin_rest_s = "2"', ['number, got "2"']),
    "a section that does not exist": ("[pushes]\nmin_rest_s = 2", ["unknown section [pushes]", "push"]),
}


def _load(text: str):
    return config_from_dict(tomllib.loads(text))


@pytest.mark.parametrize("case", list(REFUSED))
def test_refused_values_name_the_key(case):
    text, words = REFUSED[case]
    with pytest.raises(ConfigError) as caught:
        _load(text)
    message = str(caught.value)
    assert "\n" not in message
    for word in words:
        assert word in message, (word, message)


@pytest.mark.parametrize("text", [
    "[tracking]\ncounts_per_color = { red = 3, blue = 0 }",
    '[[detection.colors]]\nname = "purple"\nhue_ranges_deg = [[270.0, 300.0]]\n'
    "[tracking]\ncounts_per_color = { purple = 2 }",
    "[push]\nmin_rest_s = 60.0\nspeed_window_s = 60.0\nhidden_rest_max_s = 60.0\n[tracking]\ninit_s = 600.0\n"
    "candidate_confirm_s = 60.0\nextra_confirm_s = 600.0\ncandidate_max_gap_s = 60.0\nhold_still_s = 60.0\n"
    "hold_release_s = 60.0",
    RED_ONLY + "hue_ranges_deg = [[10.0, 12.0]]",
    RED_ONLY + "hue_ranges_deg = [[0.0, 360.0]]",
    RED_ONLY + "hue_ranges_deg = [[359.0, 1.0]]",
])
def test_values_at_the_edges_load(text):
    _load(text)


@pytest.mark.parametrize("body, message", [
    ("hue_ranges_deg = [[345.0, 400.0]]",
     "detection.colors[red].hue_ranges_deg = (345.0, 400.0) must lie in [0, 360] degrees"),
    ("hue_ranges_deg = [[345.0, 15.0]]\nmin_saturation = 3",
     "detection.colors[red].min_saturation = 3.0 is outside the allowed range [0.0, 1.0]"),
])
def test_a_colour_class_error_names_its_key_once(body, message):
    with pytest.raises(ConfigError) as caught:
        _load(RED_ONLY + body)
    assert str(caught.value) == message
