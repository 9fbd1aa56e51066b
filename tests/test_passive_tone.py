"""The passive variants of the shipped parameter files hold their neck upright before the pulse,
as the thesis defines its passive model (Ch 5.3: the constant activation "necessary ... for
maintaining" the neck upright).  The thesis' own value, 0.02257, holds the thesis' neck
(tests/test_physics.py checks it against a moment balance); each shipped file changes the neck,
so its passive variants carry their own value.  A new file that leaves the value stale fails
here (with the thesis' 0.02257 the two-pivot file's head rests 9.1 deg flexed)."""
import math

import pytest

from orchestrator.experiments import passive_tone
from orchestrator.experiments.scenario import load

PASSIVE_WITH_FILE = [("validate_nbdl15", "calibrated-passive"),
                     ("validate_nbdl15", "two-pivot-passive"),
                     ("validate_nbdl12", "calibrated-passive"),
                     ("validate_nbdl12", "two-pivot-passive")]


def _tone(scenario, variant):
    params = load(scenario).variant(variant).parameters
    values = {params[name] for name in passive_tone.TONE}
    assert len(values) == 1, f"{scenario} [{variant}]: excitation and initial active state differ"
    return values.pop()


@pytest.mark.parametrize("scenario, variant", PASSIVE_WITH_FILE)
def test_the_shipped_tone_holds_the_head_upright(scenario, variant):
    tone = _tone(scenario, variant)
    angle = passive_tone.pre_pulse_angle(scenario, variant, tone)
    assert abs(math.degrees(angle)) < 0.2, (scenario, variant, tone, math.degrees(angle))
    # and the thesis' tone does not (else this test could not tell)
    assert abs(math.degrees(passive_tone.pre_pulse_angle(scenario, variant, 0.02257))) > 1.0


@pytest.mark.parametrize("variant", ["calibrated-passive", "two-pivot-passive"])
def test_the_shipped_tone_is_the_holding_activation(variant):
    found = passive_tone.holding_activation("validate_nbdl15", variant, xtol=1e-8)
    assert found == pytest.approx(_tone("validate_nbdl15", variant), abs=5e-6)


def test_a_neck_no_tone_can_hold_is_refused_by_name():
    # an extensor of 20 N: at 0.3 activation 6 N, far below what the head's weight asks
    with pytest.raises(ValueError, match=r"validate_nbdl15 \[thesis-passive\]: no extensor"):
        passive_tone.holding_activation("validate_nbdl15", "thesis-passive",
                                        overrides={"plant.Fmax_ext": 20.0})
