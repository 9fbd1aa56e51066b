"""SMCController: the sliding mode controller (stretch reflex) of CNTRH3."""
import math

from pythonfmu import Fmi2Slave

from plant_src import fmi_interface
from plant_src.fmi_interface import (Var, declare, init_guard, restore, snapshot,
                                     step_guard)


@fmi_interface.slave("Sliding mode controller of the head-neck angle (stretch reflex)")
class SMCController(Fmi2Slave):
    """Sliding mode control on the controller model of Eq 3.1 (model-spec §4).

    x1 (AC) lumps excitation and activation: ẋ1 = (u − x1)/τe; the angle obeys
    ẍ2 = c1 sin x2 − c2 x2 + c3 x1.  With e = φ − φ_ref,
    s = ë + 2λė + λ²e and the law enforces ṡ = −K·sat(s/Φ):

        u = sat((−f − 2λ·ë − λ²·ė + φ_ref''' − K·sat(s/Φ)) / B),
        f = (c1 cos φ − c2)·φ̇ − (c3/τe)·x1,  B = c3/τe.

    u > 0 drives the flexor, u < 0 the extensor.  Step order as CNTRH3 step
    8-9: the new u uses the old x1, then x1 integrates the *previous* u.
    """

    INTERFACE = (
        Var("phi", "input", "rad", 0.0, "joint angle (estimated or true)"),
        Var("phi_dot", "input", "rad/s", 0.0, "joint velocity (estimated or true)"),
        Var("phi_ddot", "input", "rad/s2", 0.0, "joint acceleration (estimated or true)"),
        Var("phi_ref", "input", "rad", 0.0, "setpoint angle; may jump"),
        Var("phi_ref_dot", "input", "rad/s", 0.0, "setpoint velocity (trajectory tracking)"),
        Var("phi_ref_ddot", "input", "rad/s2", 0.0, "setpoint acceleration (trajectory tracking)"),
        Var("phi_ref_dddot", "input", "rad/s3", 0.0, "setpoint jerk (trajectory tracking)"),

        Var("u", "output", "1", 0.0, "neural input, -1..1, + flexor"),
        Var("u_flex", "output", "1", 0.0, "flexor (agonist) neural input max(u, 0)"),
        Var("u_ext", "output", "1", 0.0, "extensor (antagonist) neural input max(-u, 0)"),
        Var("s", "output", "rad/s2", 0.0, "sliding variable"),
        Var("x1", "output", "1", 0.0, "lumped neural/activation state AC of the controller model"),

        Var("lam", "parameter", "1/s", 30.0, "sliding surface bandwidth lambda"),
        Var("K", "parameter", "rad/s3", 6000.0, "switching gain"),
        Var("Phi", "parameter", "rad/s2", 30.0, "boundary layer width; 0 = pure sign(s)"),
        Var("c1", "parameter", "1/s2", 47.0, "controller model gravity term"),
        Var("c2", "parameter", "1/s2", 60.0, "controller model stiffness term"),
        Var("c3", "parameter", "rad/s2", 420.0, "controller model muscle torque per unit x1"),
        Var("tau_e", "parameter", "s", 0.045, "controller model neural time constant"),
    )
    INPUTS = ("phi", "phi_dot", "phi_ddot", "phi_ref", "phi_ref_dot", "phi_ref_ddot",
              "phi_ref_dddot")
    STATE = ()
    POSITIVE = ("lam", "K", "c3", "tau_e")
    NONNEGATIVE = ("Phi",)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        declare(self, self.INTERFACE)

    @init_guard
    def exit_initialization_mode(self):
        pass

    @step_guard
    def do_step(self, current_time, step_size):
        lam, Phi, tau = self.lam, self.Phi, self.tau_e
        e1 = self.phi - self.phi_ref
        e2 = self.phi_dot - self.phi_ref_dot
        e3 = self.phi_ddot - self.phi_ref_ddot
        s = e3 + 2.0 * lam * e2 + lam * lam * e1
        if Phi > 0.0:
            r = s / Phi
            sw = r if -1.0 <= r <= 1.0 else math.copysign(1.0, r)
        else:
            sw = math.copysign(1.0, s) if s else 0.0
        v = self.phi_ref_dddot - 2.0 * lam * e3 - lam * lam * e2 - self.K * sw
        x1 = self.x1
        B = self.c3 / tau
        f = (self.c1 * math.cos(self.phi) - self.c2) * self.phi_dot - B * x1
        u = (-f + v) / B
        u = u if -1.0 <= u <= 1.0 else math.copysign(1.0, u)
        self.x1 = x1 + step_size * (self.u - x1) / tau
        self.s = s
        self.u = u
        self.u_flex = u if u > 0.0 else 0.0
        self.u_ext = -u if u < 0.0 else 0.0
        return True

    def _get_fmu_state(self):
        return snapshot(self, self.INTERFACE, self.STATE)

    def _set_fmu_state(self, state):
        restore(self, state)
