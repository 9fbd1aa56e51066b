"""The passive neck's tone: the constant extensor activation that holds a neck upright.

The thesis' passive model (Ch 5.3) keeps "a constant muscle activation that is equal to the
necessary activation for maintaining the one-pivot neck model in an upright position":
A_ext = 0.02257 with the flexor silent for the thesis' neck (docs/model.md §2.6, checked
there against a moment balance).  A parameter file that changes the neck (joint stiffness,
muscle forces, the two-pivot linkage) changes that activation; the thesis' value then lets the
passive head sag before the pulse (9.1 deg flexed for ``calibrated_two_pivot.ssv``) and its
rating pays for the offset.  :func:`holding_activation` finds a passive variant's own tone by
running its settling phase: the activation whose head rotation relative to T1 is zero at the
end of it (the pulse starts at the scenario's time offset, 1 s).  The shipped passive
variants carry the value in their scenario file (``validate_nbdl15``/``validate_nbdl12``);
``tests/test_passive_tone.py`` checks that it still holds the neck upright.

Units: activations dimensionless (0-1), angles rad (+ = flexion), times s of model time.
"""
import math

ANGLE = "plant.head_rel_t1"
TONE = ("plant.u_ext", "plant.act_ext0")    # the passive systems' constant excitation and its
#                                              initial active state (equal: no transient)
BRACKET = (0.0, 0.3)                        # activations searched


def pre_pulse_angle(scenario, variant, activation, at=0.95, overrides=None):
    """Head rotation relative to T1 [rad] at model time ``at`` [s] of ``variant`` of
    ``scenario`` run in-process with the extensor's tone set to ``activation`` (and the
    parameter ``overrides``, {"component.name": value}, on top)."""
    from orchestrator.experiments import runner
    values = dict(overrides or {}, **{name: float(activation) for name in TONE})
    out = runner.run(scenario, variant=variant, mode="inprocess", stop=at, overrides=values)
    return float(out.result[ANGLE][-1])


def holding_activation(scenario, variant, at=0.95, overrides=None, xtol=1e-7):
    """The extensor activation (flexor silent) for which ``variant`` of ``scenario`` (with
    the parameter ``overrides`` on top) has its head upright relative to T1 at model time
    ``at`` [s], by Brent's method over :data:`BRACKET`.  Raises ValueError naming the
    variant when no activation there holds it (the angle does not change sign)."""
    from scipy.optimize import brentq
    angles = {}                 # activation -> angle: brentq asks for the bracket's ends too

    def angle(a):
        if a not in angles:
            angles[a] = pre_pulse_angle(scenario, variant, a, at, overrides)
        return angles[a]

    lo, hi = (angle(a) for a in BRACKET)
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo * hi > 0:
        raise ValueError(f"{scenario} [{variant}]: no extensor activation in {BRACKET} holds the "
                         f"head upright at {at} s (angle {lo:.4g} rad at {BRACKET[0]}, "
                         f"{hi:.4g} rad at {BRACKET[1]})")
    return brentq(angle, *BRACKET, xtol=xtol)
