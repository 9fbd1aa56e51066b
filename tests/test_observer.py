"""NeckObserver.fmu fed with measurements from its own internal model."""
import math

import numpy as np
import pytest
from scipy import signal

from plant_src import physics as ph

H = 5e-5


def u_flex(t):
    return 0.10 + 0.05 * math.sin(2 * math.pi * 1.5 * t)


def u_ext(t):
    return 0.09


def truth(T):
    """The internal model itself (explicit Euler, FORTRAN τ rule), driven by u_flex/u_ext."""
    model = ph.make_internal_model(ph.InternalModel())
    phi = w = Ef = Af = Ee = Ae = 0.0
    out = []
    for k in range(int(round(T / H)) + 1):
        t = k * H
        F, vf, ve = model(phi, w, Af, Ae)
        out.append((t, phi, w))
        tf = ph.activation_tau("fortran", Ef, Af, vf)
        te = ph.activation_tau("fortran", Ee, Ae, ve)
        phi, w, Ef, Af, Ee, Ae = (phi + H * w, w + H * F, Ef + H * (u_flex(t) - Ef) / 0.045,
                                  Af + H * (Ef - Af) / tf, Ee + H * (u_ext(t) - Ee) / 0.045,
                                  Ae + H * (Ee - Ae) / te)
    return np.array(out)


def observe(stepper, fmu, params, meas_phi, meas_w, T):
    s = stepper(fmu, params, {"phi_meas": meas_phi[0], "phi_dot_meas": meas_w[0]}).init()
    est = [s.get("phi_hat", "phi_dot_hat")]
    for k in range(int(round(T / H))):
        t = k * H
        assert s.step(H, {"phi_meas": meas_phi[k], "phi_dot_meas": meas_w[k],
                          "u_flex": u_flex(t), "u_ext": u_ext(t)}) == 0, s.errors()
        est.append(s.get("phi_hat", "phi_dot_hat"))
    return np.array(est)


@pytest.fixture(scope="module")
def true_motion():
    tr = truth(2.0)
    assert -1.2 < tr[:, 1].min() < -0.5            # a real motion (falls into extension)
    return tr


def lag2_zoh(x, tau=0.0125):
    """The delay model 1/(1+sτ)², discretised by scipy (independent of lti.py)."""
    A = np.array([[0.0, 1.0], [-1 / tau ** 2, -2 / tau]])
    B = np.array([[0.0], [1 / tau ** 2]])
    C, D = np.array([[1.0, 0.0]]), np.array([[0.0]])
    sysd = signal.cont2discrete((A, B, C, D), H, method="zoh")
    _, y, _ = signal.dlsim(sysd, x)
    return y[:, 0]


def test_undelayed_estimate_converges_with_the_patch_dynamics(stepper, fmus, true_motion):
    t, phi, w = true_motion.T
    est = observe(stepper, fmus["NeckObserver"], {"delay": 0.0, "phi_hat0": 0.2}, phi, w, 2.0)
    err = np.abs(est[:, 0] - phi)
    # inside the velocity patch the position error decays as e^(−K1 t) (Eq 4.3, K1 = 10)
    for tt in (0.1, 0.2, 0.3):
        k = int(round(tt / H))
        assert err[k] == pytest.approx(0.2 * math.exp(-10.0 * tt), rel=0.15)
    assert err[int(round(1.0 / H))] < 1e-4
    assert np.abs(est[-4000:, 1] - w[-4000:]).max() < 1e-3


def test_delayed_observer_converges_to_the_undelayed_truth(stepper, fmus, true_motion):
    t, phi, w = true_motion.T
    est = observe(stepper, fmus["NeckObserver"], {"delay": 0.025, "phi_hat0": 0.2},
                  lag2_zoh(phi), lag2_zoh(w), 2.0)
    err = np.abs(est[:, 0] - phi)
    assert err[int(round(0.5 / H))] < 1e-3
    assert err[int(round(1.0 / H))] < 1e-6
    assert err[-1] < 1e-9
    assert abs(est[-1, 1] - w[-1]) < 1e-8


@pytest.mark.parametrize("params", [
    {"measurement": "pos", "K1": 1.0, "K2": 1280.0},       # Sec 4.5
    {"switching": "sign"},                                  # Eq 4.4
    {"method": "transport"}, {"method": "pade"},
])
def test_variants_run_and_reduce_the_error(stepper, fmus, true_motion, params):
    t, phi, w = true_motion.T
    p = dict({"delay": 0.0, "phi_hat0": 0.1}, **params)
    est = observe(stepper, fmus["NeckObserver"], p, phi, w, 1.0)
    err = np.abs(est[:, 0] - phi[:len(est)])
    assert np.isfinite(est).all()
    assert err[-2000:].max() < 0.3 * err[0]


def test_acceleration_estimate_includes_the_correction(stepper, fmus):
    """ACCH = internal-model acceleration at the estimate − K2·sat(velocity error)."""
    model = ph.make_internal_model(ph.InternalModel())
    s = stepper(fmus["NeckObserver"], {"delay": 0.0}, {"phi_meas": 0.0}).init()
    for k in range(200):
        s.step(H, {"phi_meas": 0.01 * k * H, "phi_dot_meas": 0.5 + 3.0 * k * H, "u_flex": 0.3})
        phi, w, acc, Af, Ae, ev = s.get("phi_hat", "phi_dot_hat", "phi_ddot_hat", "A_flex_hat",
                                        "A_ext_hat", "e_vel")
        assert acc == pytest.approx(model(phi, w, Af, Ae)[0] - 160.0 * max(-1.0, min(1.0, ev)),
                                    rel=1e-12, abs=1e-12)
    assert ev < -0.1                       # the correction was active


def test_bad_input_and_parameters(stepper, fmus):
    s = stepper(fmus["NeckObserver"]).init()
    assert s.step(H, {"phi_meas": math.nan}) >= 2 and "phi_meas" in s.errors()
    for name, value, allowed in (("measurement", "vel", "['posvel', 'pos']"),
                                 ("switching", "tanh", "['sat', 'sign']"),
                                 ("method", "spline", "['lag2', 'transport', 'pade']")):
        bad = stepper(fmus["NeckObserver"], {name: value}).init()
        assert f"{name} = {value!r}" in bad.errors() and allowed in bad.errors()
        assert bad.step(H) >= 2
