"""Equations of the one-pivot head-neck model: the one source of truth.

Conventions (model-spec §1): sagittal plane, thorax frame x forward, z up;
φ > 0 is flexion (head forward); moments about the lower pivot, positive =
flexing; muscle lengthening velocity v > 0 = lengthening; u_flex, u_ext,
E, A are dimensionless 0..1.  SI units throughout (m, s, kg, N, N m, rad).

Contents:
  * rigid neck+head body: mass properties, acceleration-field moment, joint
    moment (deck table or 10·φ·|φ|) and damping           (model-spec §2.2-2.3)
  * straight-line muscle geometry: length, moment arm     (§2.4)
  * Hill muscle: force-length, force-velocity, passive    (§2.5)
  * neural excitation and active state, both τ rules      (§3)
  * the plant right-hand side and a fixed-step RK4        (§2.3)
  * the observer's internal model of CNTRH3               (§5.2)

Pure ``math``: this module is bundled into every FMU that needs it, so an
exported FMU needs nothing but a Python interpreter.
"""
from dataclasses import dataclass, field
import math

# --- Hill muscle shape constants (deck MUSCLES block, also in CNTRH3) -------
SK = 0.54          # force-length width [-]
CESH = 0.25        # shortening curvature of force-velocity [-]
CESHL = 0.075      # lengthening curvature [-]
CEML = 1.5         # eccentric force ceiling [-]
PEMAX = 0.80       # MADYMO PE strain parameter: C2 = PES/PEMAX [-]
PES = 10.0         # PE shape [-]

# Deck joint table "neck lower joint flexion" (model-spec §2.3), = 10·φ·|φ| at the nodes.
JOINT_TABLE_PHI = (-1.745, -1.396, -1.047, -0.698, -0.349, 0.0,
                   0.349, 0.698, 1.047, 1.396, 1.745)
JOINT_TABLE_M = (-30.45, -19.49, -10.96, -4.87, -1.22, 0.0,
                 1.22, 4.87, 10.96, 19.49, 30.45)
JOINT_TABLE_C = 10.0   # N m/rad², the c of Eq 2.1 the table was made with


# --- rigid body ---------------------------------------------------------------
def mass_properties(m_neck, I_neck, cg_neck, m_head, I_head, cg_head, neck_length):
    """Inertia about the lower pivot and first moment of neck+head.

    ``cg_neck`` is in the neck frame (origin at the lower pivot), ``cg_head`` in
    the head frame (origin at the upper pivot, ``neck_length`` above).  Returns
    ``(I [kg m²], S_x [kg m], S_z [kg m])`` in the neck frame.
    """
    hx, hz = cg_head[0], cg_head[1] + neck_length
    nx, nz = cg_neck
    inertia = I_neck + m_neck * (nx * nx + nz * nz) + I_head + m_head * (hx * hx + hz * hz)
    return inertia, m_neck * nx + m_head * hx, m_neck * nz + m_head * hz


def field_acceleration(a_T1_x, a_T1_z, g):
    """Acceleration field (a_x, a_z) [m/s²] for a T1 acceleration and gravity g.

    The thorax frame accelerates with T1; in it every body feels −a_T1 plus
    gravity (0, −g).  A frontal impact (T1 decelerating, a_T1_x < 0) gives
    a_x > 0 and flexes the neck.
    """
    return -a_T1_x, -g - a_T1_z


def field_moment(phi, S_x, S_z, a_x, a_z):
    """Moment [N m, + flexing] of a homogeneous acceleration field on the body.

    r(φ) = R(φ)·r_n with R = [[cos, sin], [−sin, cos]]; the moment about +y of
    force m·a at r is m(r_z a_x − r_x a_z), summed into the first moment S.
    """
    c, s = math.cos(phi), math.sin(phi)
    return (-S_x * s + S_z * c) * a_x - (S_x * c + S_z * s) * a_z


def joint_table_moment(phi, xs=JOINT_TABLE_PHI, ms=JOINT_TABLE_M):
    """Elastic joint moment magnitude f(φ) [N m] by linear interpolation of the
    deck table, extrapolated linearly outside it.  The restoring moment is −f(φ)."""
    n = len(xs)
    if phi <= xs[1]:
        i = 0
    elif phi >= xs[n - 2]:
        i = n - 2
    else:
        # uniform table: direct index, then correct for rounding of the nodes
        i = int((phi - xs[0]) / (xs[n - 1] - xs[0]) * (n - 1))
        if phi < xs[i]:
            i -= 1
        elif phi > xs[i + 1]:
            i += 1
    x0, x1 = xs[i], xs[i + 1]
    m0, m1 = ms[i], ms[i + 1]
    return m0 + (m1 - m0) * (phi - x0) / (x1 - x0)


def joint_analytic_moment(phi, c=JOINT_TABLE_C):
    """Elastic joint moment magnitude c·φ·|φ| [N m] (thesis Eq 2.1)."""
    return c * phi * abs(phi)


# --- muscle geometry ----------------------------------------------------------
@dataclass(frozen=True)
class MuscleGeometry:
    """Straight-line muscle: origin on the thorax, insertion on the head.

    ``origin`` is in the thorax frame; ``insertion`` in the head frame
    (origin at the upper pivot, parallel to the neck frame).  Metres.
    """

    origin: tuple
    insertion: tuple


FLEXOR = MuscleGeometry(origin=(0.0304, 0.0), insertion=(0.0073, 0.0377))
EXTENSOR = MuscleGeometry(origin=(-0.0666, 0.0218), insertion=(-0.0152, 0.0357))
PIVOT = (-0.031, 0.011)       # lower pivot P in the thorax frame [m]
NECK_LENGTH = 0.129           # lower to upper pivot [m]


def muscle_path(phi, ox, oz, rx, rz, px, pz):
    """Length L [m] and moment arm [m, + flexing] of a straight muscle.

    (ox, oz): origin in the thorax frame; (rx, rz): insertion relative to the
    lower pivot in the neck frame; (px, pz): the pivot in the thorax frame.
    The arm is r × u (u: unit vector insertion→origin) and equals −dL/dφ, so
    the lengthening velocity is v = −arm·φ̇.
    """
    c, s = math.cos(phi), math.sin(phi)
    qx = c * rx + s * rz          # insertion relative to the pivot, thorax frame
    qz = -s * rx + c * rz
    dx = ox - px - qx
    dz = oz - pz - qz
    length = math.sqrt(dx * dx + dz * dz)
    return length, (qz * dx - qx * dz) / length


def insertion_from_pivot(geometry, neck_length=NECK_LENGTH):
    """Insertion relative to the lower pivot in the neck frame [m]."""
    return geometry.insertion[0], geometry.insertion[1] + neck_length


# --- Hill muscle --------------------------------------------------------------
def force_length(L_r, sk=SK):
    """Active force-length factor exp(−((L_r − 1)/SK)²) [-]."""
    x = (L_r - 1.0) / sk
    return math.exp(-x * x)


def force_velocity(v_r, cesh=CESH, ceshl=CESHL, ceml=CEML):
    """Force-velocity factor [-] of v_r = v/VMAX (v > 0 lengthening); 1 at v_r = 0."""
    if v_r <= 0.0:
        if v_r <= -1.0:
            return 0.0
        return (1.0 + v_r) / (1.0 - v_r / cesh)
    return (1.0 + v_r * ceml / ceshl) / (1.0 + v_r / ceshl)


def pe_constants(pemax=PEMAX, pes=PES):
    """MADYMO's PE constants (C1, C2) = (1/(e^PES − 1), PES/PEMAX)."""
    return 1.0 / (math.exp(pes) - 1.0), pes / pemax


PE_C1, PE_C2 = pe_constants()


def passive_force(L_r, fmax, c1=PE_C1, c2=PE_C2, slack=True):
    """Parallel-element force Fmax·C1·(exp(C2(L_r − 1)) − 1) [N].

    With ``slack`` (MADYMO, the plant) it is zero for L_r ≤ 1; without (CNTRH3's
    internal model) the formula is used as written.
    """
    if slack and L_r <= 1.0:
        return 0.0
    return fmax * c1 * (math.exp(c2 * (L_r - 1.0)) - 1.0)


def muscle_force(A, L_r, v_r, fmax, c1=PE_C1, c2=PE_C2, slack=True, _fl=force_length,
                 _fv=force_velocity, _pe=passive_force):
    """Total Hill force A·Fmax·FL·FV + F_PE [N] (model-spec §2.5)."""
    return A * fmax * _fl(L_r) * _fv(v_r) + _pe(L_r, fmax, c1, c2, slack)


# --- neural excitation and active state ---------------------------------------
TAU_E = 0.045        # neural excitation time constant [s]
TAU_ACT = 0.010      # activation [s]
TAU_DEACT = 0.040    # deactivation [s]
TAU_RULES = ("fortran", "thesis")


def activation_tau(rule, E, A, v, tau_act=TAU_ACT, tau_deact=TAU_DEACT):
    """Active-state time constant [s].

    ``fortran`` (CNTRH3, what the thesis results used): 40 ms while the muscle
    shortens (v < 0), else 10 ms.  ``thesis`` (Eq 2.3): 10 ms while E > A
    (activation), else 40 ms.
    """
    if rule == "fortran":
        return tau_deact if v < 0.0 else tau_act
    return tau_act if E > A else tau_deact


# --- plant right-hand side ----------------------------------------------------
@dataclass
class PlantParameters:
    """Physical parameters of the plant, deck values as defaults (model-spec §0)."""

    m_head: float = 4.78
    I_head: float = 0.0293
    cg_head_x: float = 0.023
    cg_head_z: float = 0.055
    m_neck: float = 1.22
    I_neck: float = 0.0100
    cg_neck_x: float = -0.0023
    cg_neck_z: float = 0.0651
    neck_length: float = NECK_LENGTH
    g: float = 9.81
    joint_c: float = JOINT_TABLE_C
    joint_damping: float = 2.0
    joint_model: str = "table"
    Fmax_flex: float = 1100.0
    Fmax_ext: float = 2500.0
    L0_flex: float = 0.128
    L0_ext: float = 0.128
    vmax: float = 0.30
    tau_e: float = TAU_E
    tau_act: float = TAU_ACT
    tau_deact: float = TAU_DEACT
    tau_rule: str = "fortran"
    flexor: MuscleGeometry = field(default=FLEXOR)
    extensor: MuscleGeometry = field(default=EXTENSOR)
    pivot: tuple = PIVOT

    def inertia(self):
        """(I, S_x, S_z) of neck+head about the lower pivot."""
        return mass_properties(self.m_neck, self.I_neck, (self.cg_neck_x, self.cg_neck_z),
                               self.m_head, self.I_head, (self.cg_head_x, self.cg_head_z),
                               self.neck_length)


def make_plant_rhs(p):
    """Return ``rhs(phi, w, Ef, Af, Ee, Ae, u_f, u_e, a_x, a_z, T_ext)``.

    State: φ [rad], ω [rad/s], excitation and active state of the flexor and
    extensor.  Inputs: excitations (0..1), field acceleration [m/s²] (see
    :func:`field_acceleration`), external torque [N m].  Returns the six
    derivatives followed by the signals (F_flex, F_ext [N], L_flex, L_ext [m],
    arm_flex, arm_ext [m], M_joint [N m]).  Constants are bound once, here,
    because the rhs runs four times per RK4 step.
    """
    inertia, S_x, S_z = p.inertia()
    inv_I = 1.0 / inertia
    px, pz = p.pivot
    ofx, ofz = p.flexor.origin
    oex, oez = p.extensor.origin
    rfx, rfz = insertion_from_pivot(p.flexor, p.neck_length)
    rex, rez = insertion_from_pivot(p.extensor, p.neck_length)
    inv_L0f, inv_L0e = 1.0 / p.L0_flex, 1.0 / p.L0_ext
    inv_vmax = 1.0 / p.vmax
    fmf, fme = p.Fmax_flex, p.Fmax_ext
    b = p.joint_damping
    c_scale = p.joint_c / JOINT_TABLE_C
    c = p.joint_c
    table = p.joint_model == "table"
    inv_te = 1.0 / p.tau_e
    rule, t_act, t_deact = p.tau_rule, p.tau_act, p.tau_deact

    # the module functions as default arguments: local lookups in the hot path
    def rhs(phi, w, Ef, Af, Ee, Ae, u_f, u_e, a_x, a_z, T_ext, _path=muscle_path,
            _force=muscle_force, _table=joint_table_moment, _field=field_moment,
            _tau=activation_tau):
        Lf, arm_f = _path(phi, ofx, ofz, rfx, rfz, px, pz)
        Le, arm_e = _path(phi, oex, oez, rex, rez, px, pz)
        vf = -arm_f * w
        ve = -arm_e * w
        Ff = _force(Af, Lf * inv_L0f, vf * inv_vmax, fmf)
        Fe = _force(Ae, Le * inv_L0e, ve * inv_vmax, fme)
        if table:
            elastic = c_scale * _table(phi)
        else:
            elastic = c * phi * abs(phi)
        M_joint = -elastic - b * w
        M = _field(phi, S_x, S_z, a_x, a_z) + M_joint + arm_f * Ff + arm_e * Fe + T_ext
        tf = _tau(rule, Ef, Af, vf, t_act, t_deact)
        te = _tau(rule, Ee, Ae, ve, t_act, t_deact)
        return (w, M * inv_I,
                (u_f - Ef) * inv_te, (Ef - Af) / tf,
                (u_e - Ee) * inv_te, (Ee - Ae) / te,
                Ff, Fe, Lf, Le, arm_f, arm_e, M_joint)

    return rhs


def rk4_step(rhs, y, h, inputs):
    """One classical RK4 step of length h [s] for the six plant states.

    ``inputs`` are held constant over the step (zero-order hold).
    """
    y0, y1, y2, y3, y4, y5 = y
    k = rhs(y0, y1, y2, y3, y4, y5, *inputs)
    h2 = 0.5 * h
    k2 = rhs(y0 + h2 * k[0], y1 + h2 * k[1], y2 + h2 * k[2], y3 + h2 * k[3],
             y4 + h2 * k[4], y5 + h2 * k[5], *inputs)
    k3 = rhs(y0 + h2 * k2[0], y1 + h2 * k2[1], y2 + h2 * k2[2], y3 + h2 * k2[3],
             y4 + h2 * k2[4], y5 + h2 * k2[5], *inputs)
    k4 = rhs(y0 + h * k3[0], y1 + h * k3[1], y2 + h * k3[2], y3 + h * k3[3],
             y4 + h * k3[4], y5 + h * k3[5], *inputs)
    h6 = h / 6.0
    return (y0 + h6 * (k[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            y1 + h6 * (k[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            y2 + h6 * (k[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
            y3 + h6 * (k[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
            y4 + h6 * (k[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
            y5 + h6 * (k[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]))


# --- observer internal model (CNTRH3, model-spec §5.2) -------------------------
@dataclass
class InternalModel:
    """Constants of the brain's internal model as CNTRH3 writes them.

    Its own geometry (lever lengths LOA/LNA/LON/LNN, angle offsets), its own
    L0, cos φ moment arms and the lumped constants 47 (m g d/I), 47.6 (c/I),
    9.52 (b/I) and 4.76 (1/I).  No CG offset, field or external torque.
    """

    LOA: float = 0.062
    LNA: float = 0.167
    LON: float = 0.037
    LNN: float = 0.160
    off_L_flex: float = 0.1222
    off_v_flex: float = 0.122
    off_L_ext: float = 0.1745
    off_v_ext: float = 0.174
    L0_flex: float = 0.172
    L0_ext: float = 0.1578
    vmax: float = 0.30
    Fmax_flex: float = 1100.0
    Fmax_ext: float = 2500.0
    pe_c1: float = 4.5e-5
    pe_c2: float = 12.5
    gravity: float = 47.0
    stiffness: float = 47.6
    damping: float = 9.52
    inv_inertia: float = 4.76


def make_internal_model(m):
    """Return ``model(phi, w, A_f, A_e) -> (F [rad/s²], v_flex, v_ext [m/s])``.

    F is the internal model's angular acceleration; v are its muscle
    lengthening velocities (VAG, VAN), which switch the activation τ.
    """
    kf = m.LOA * m.LNA
    ke = m.LON * m.LNN
    sqf = m.LOA * m.LOA + m.LNA * m.LNA
    sqe = m.LON * m.LON + m.LNN * m.LNN
    inv_L0f, inv_L0e, inv_vmax = 1.0 / m.L0_flex, 1.0 / m.L0_ext, 1.0 / m.vmax
    fmf, fme, c1, c2 = m.Fmax_flex, m.Fmax_ext, m.pe_c1, m.pe_c2
    oLf, ovf, oLe, ove = m.off_L_flex, m.off_v_flex, m.off_L_ext, m.off_v_ext
    grav, stiff, damp, inv_I = m.gravity, m.stiffness, m.damping, m.inv_inertia

    def model(phi, w, A_f, A_e):
        c, s = math.cos(phi), math.sin(phi)
        Lf = math.sqrt(sqf - 2.0 * kf * math.sin(phi + oLf))
        vf = -(kf / Lf) * (c - ovf * s) * w
        Le = math.sqrt(sqe + 2.0 * ke * math.sin(phi - oLe))
        ve = (ke / Le) * (c + ove * s) * w
        Ff = muscle_force(A_f, Lf * inv_L0f, vf * inv_vmax, fmf, c1, c2, slack=False)
        Fe = muscle_force(A_e, Le * inv_L0e, ve * inv_vmax, fme, c1, c2, slack=False)
        M_f = (kf / Lf) * c * Ff
        M_e = (ke / Le) * c * Fe
        F = (grav * s - stiff * phi * abs(phi) - damp * w + inv_I * M_f - inv_I * M_e)
        return F, vf, ve

    return model
