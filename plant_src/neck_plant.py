"""NeckPlant: the MADYMO side of the thesis as an FMI 2.0 co-simulation slave.

One rigid neck+head body on a lower pivot of a moving thorax, two Hill
muscles with their own excitation/active-state dynamics, gravity and the T1
acceleration as a field, joint table and damping.  Equations: physics.py.
"""
import math

from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Status

from plant_src import physics
from plant_src import fmi_interface
from plant_src.fmi_interface import (Var, declare, init_guard, restore, snapshot,
                                     step_guard)

_D = physics.PlantParameters()


@fmi_interface.slave("One-pivot neuromuscular head-neck plant (pendulum + 2 Hill muscles)")
class NeckPlant(Fmi2Slave):
    """One-pivot head-neck plant (model-spec §2-§3).

    Signs: φ > 0 flexion; torques + flexing; a_T1 positive forward/up and
    gravity-free (the plant adds gravity); arms signed, + flexing.
    """

    INTERFACE = (
        Var("u_flex", "input", "1", 0.0, "neural excitation input of the flexor, 0..1 (clipped)"),
        Var("u_ext", "input", "1", 0.0, "neural excitation input of the extensor, 0..1 (clipped)"),
        Var("a_T1_x", "input", "m/s2", 0.0, "T1 acceleration, sled frame, + forward, gravity-free"),
        Var("a_T1_z", "input", "m/s2", 0.0, "T1 acceleration, sled frame, + up, gravity-free"),
        Var("T_ext", "input", "N.m", 0.0, "external torque at the lower pivot, + flexing"),

        Var("phi", "output", "rad", 0.0, "lower-pivot joint angle, + flexion"),
        Var("phi_dot", "output", "rad/s", 0.0, "joint angular velocity"),
        Var("phi_ddot", "output", "rad/s2", 0.0, "joint angular acceleration at the end of the step"),
        Var("E_flex", "output", "1", 0.0, "neural excitation state of the flexor"),
        Var("E_ext", "output", "1", 0.0, "neural excitation state of the extensor"),
        Var("A_flex", "output", "1", 0.0, "active state of the flexor"),
        Var("A_ext", "output", "1", 0.0, "active state of the extensor"),
        Var("F_flex", "output", "N", 0.0, "flexor force, CE + PE"),
        Var("F_ext", "output", "N", 0.0, "extensor force, CE + PE"),
        Var("L_flex", "output", "m", 0.0, "flexor length"),
        Var("L_ext", "output", "m", 0.0, "extensor length"),
        Var("arm_flex", "output", "m", 0.0, "flexor moment arm, signed, + flexing"),
        Var("arm_ext", "output", "m", 0.0, "extensor moment arm, signed, + flexing"),
        Var("M_joint", "output", "N.m", 0.0, "joint moment (elastic + damping), + flexing"),
        Var("M_muscles", "output", "N.m", 0.0, "moment of both muscles, + flexing"),

        Var("m_head", "parameter", "kg", _D.m_head, "head mass"),
        Var("I_head", "parameter", "kg.m2", _D.I_head, "head sagittal inertia about its CG"),
        Var("cg_head_x", "parameter", "m", _D.cg_head_x, "head CG x in the head frame (upper pivot)"),
        Var("cg_head_z", "parameter", "m", _D.cg_head_z, "head CG z in the head frame (upper pivot)"),
        Var("m_neck", "parameter", "kg", _D.m_neck, "neck mass"),
        Var("I_neck", "parameter", "kg.m2", _D.I_neck, "neck sagittal inertia about its CG"),
        Var("cg_neck_x", "parameter", "m", _D.cg_neck_x, "neck CG x in the neck frame (lower pivot)"),
        Var("cg_neck_z", "parameter", "m", _D.cg_neck_z, "neck CG z in the neck frame (lower pivot)"),
        Var("neck_length", "parameter", "m", _D.neck_length, "lower to upper pivot distance"),
        Var("g", "parameter", "m/s2", _D.g, "gravitational acceleration"),
        Var("joint_c", "parameter", "N.m/rad2", _D.joint_c,
            "joint stiffness c of M = -c*phi*|phi| (the deck table is scaled by c/10)"),
        Var("joint_damping", "parameter", "N.m.s/rad", _D.joint_damping, "joint viscous damping"),
        Var("joint_model", "parameter", "", _D.joint_model,
            "joint elastic moment: deck 11-point table or analytic c*phi*|phi|",
            kind="String", choices=("table", "analytic")),
        Var("Fmax_flex", "parameter", "N", _D.Fmax_flex, "flexor maximal isometric force"),
        Var("Fmax_ext", "parameter", "N", _D.Fmax_ext, "extensor maximal isometric force"),
        Var("L0_flex", "parameter", "m", _D.L0_flex, "flexor optimal CE length"),
        Var("L0_ext", "parameter", "m", _D.L0_ext, "extensor optimal CE length"),
        Var("vmax", "parameter", "m/s", _D.vmax, "maximal CE shortening velocity (both muscles)"),
        Var("tau_e", "parameter", "s", _D.tau_e, "neural excitation time constant"),
        Var("tau_act", "parameter", "s", _D.tau_act, "active-state activation time constant"),
        Var("tau_deact", "parameter", "s", _D.tau_deact, "active-state deactivation time constant"),
        Var("tau_rule", "parameter", "", _D.tau_rule,
            "active-state time-constant switch: fortran = by sign of muscle velocity "
            "(CNTRH3), thesis = activation while E > A (Eq 2.3)",
            kind="String", choices=physics.TAU_RULES),
        Var("phi0", "parameter", "rad", 0.0, "initial joint angle"),
        Var("phi_dot0", "parameter", "rad/s", 0.0, "initial joint angular velocity"),
        Var("act_flex0", "parameter", "1", 0.0, "initial excitation and active state of the flexor"),
        Var("act_ext0", "parameter", "1", 0.0, "initial excitation and active state of the extensor"),
        Var("max_substep", "parameter", "s", 1e-4, "largest internal RK4 step"),
    )
    INPUTS = ("u_flex", "u_ext", "a_T1_x", "a_T1_z", "T_ext")
    POSITIVE = ("m_head", "I_head", "m_neck", "I_neck", "neck_length", "Fmax_flex", "Fmax_ext",
                "L0_flex", "L0_ext", "vmax", "tau_e", "tau_act", "tau_deact", "max_substep")
    NONNEGATIVE = ("joint_damping", "joint_c", "act_flex0", "act_ext0", "g")
    STATE = ("_y", "_clip_warned", "_held")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        declare(self, self.INTERFACE)
        self._y = (0.0,) * 6
        self._clip_warned = False
        self._build()
        self._held = (0.0, 0.0, 0.0, -self.g, 0.0)
        self._sig = None

    # --- FMI life cycle ---------------------------------------------------
    @init_guard
    def exit_initialization_mode(self):
        self._build()
        self._y = (self.phi0, self.phi_dot0, self.act_flex0, self.act_flex0,
                   self.act_ext0, self.act_ext0)
        self._publish(self._inputs())

    @step_guard
    def do_step(self, current_time, step_size):
        inputs = self._inputs()
        n = max(1, math.ceil(step_size / self.max_substep - 1e-9))
        h = step_size / n
        y, rhs = self._y, self._rhs
        for _ in range(n):
            y = physics.rk4_step(rhs, y, h, inputs)
        if not math.isfinite(sum(y)):       # one check for all six states (nan/inf propagate)
            self.log(f"state became non-finite at t = {current_time + step_size!r} s: {y}",
                     Fmi2Status.error)
            return False
        self._y = y
        self._publish(inputs)
        return True

    # --- internals --------------------------------------------------------
    def _build(self):
        p = physics.PlantParameters(**{k: getattr(self, k) for k in (
            "m_head", "I_head", "cg_head_x", "cg_head_z", "m_neck", "I_neck", "cg_neck_x",
            "cg_neck_z", "neck_length", "g", "joint_c", "joint_damping", "joint_model",
            "Fmax_flex", "Fmax_ext", "L0_flex", "L0_ext", "vmax", "tau_e", "tau_act",
            "tau_deact", "tau_rule")})
        self._rhs = physics.make_plant_rhs(p)

    def _inputs(self):
        """Held inputs of one step: clipped excitations, field, torque."""
        u_f, u_e = self.u_flex, self.u_ext
        if not (0.0 <= u_f <= 1.0 and 0.0 <= u_e <= 1.0):
            if not self._clip_warned:
                self.log(f"u_flex = {u_f!r} / u_ext = {u_e!r} outside 0..1: clipped "
                         "(warned once per run)", Fmi2Status.warning)
                self._clip_warned = True
            u_f, u_e = min(max(u_f, 0.0), 1.0), min(max(u_e, 0.0), 1.0)
        a_x, a_z = physics.field_acceleration(self.a_T1_x, self.a_T1_z, self.g)
        return (u_f, u_e, a_x, a_z, self.T_ext)

    def _publish(self, inputs):
        (self.phi, self.phi_dot, self.E_flex, self.A_flex, self.E_ext, self.A_ext) = self._y
        self._held = inputs
        self._sig = None

    # Outputs that need the right-hand side at the new state are computed when a
    # host reads them: a closed loop that reads only φ, φ̇ saves one rhs per step.
    def _signals(self):
        if self._sig is None:
            self._sig = self._rhs(*self._y, *self._held)
        return self._sig

    phi_ddot = property(lambda self: self._signals()[1])
    F_flex = property(lambda self: self._signals()[6])
    F_ext = property(lambda self: self._signals()[7])
    L_flex = property(lambda self: self._signals()[8])
    L_ext = property(lambda self: self._signals()[9])
    arm_flex = property(lambda self: self._signals()[10])
    arm_ext = property(lambda self: self._signals()[11])
    M_joint = property(lambda self: self._signals()[12])
    M_muscles = property(lambda self: self._signals()[10] * self._signals()[6]
                         + self._signals()[11] * self._signals()[7])

    def _get_fmu_state(self):
        return snapshot(self, self.INTERFACE, self.STATE)

    def _set_fmu_state(self, state):
        restore(self, state)
        self._y, self._held = tuple(self._y), tuple(self._held)
        self._build()
        self._sig = None
