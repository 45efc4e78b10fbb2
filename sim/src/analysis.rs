//! `flexjoint analyze`: the sampled-data torque loop linearised about q = 0 — closed-loop poles,
//! gain and phase margins, and the delay margin in microseconds.
//!
//! Why: the timing figures of the real-time processes mean something for control only next to
//! this margin. A loop delay (sensor stamp → command applied) above it destabilises the joint.
//!
//! Model (exact for the linearised plant, no approximation of the delay):
//! - plant: x = [q, q', θm, θm'], the joint model's own Jacobian (`JointModel::jacobian`) at q = 0
//!   (sin q ≈ q), zero-order-held input τm, discretised with the matrix exponential; an input
//!   delay d = m T + r (0 ≤ r < T) makes the input over [kT, kT + r) the command of k − m − 1 and
//!   over [kT + r, (k+1)T) that of k − m (the modified z-transform:
//!   Γ0 = ∫₀^{T−r} e^{Aσ}dσ B, Γ1 = e^{A(T−r)} ∫₀^{r} e^{Aσ}dσ B), with the m + 1 past commands as
//!   extra states;
//! - controller: PD with τ' from the encoders, τ = Cτ x, τ' = Cτ' x, so PD is the state feedback
//!   u = −(Kp Cτ + Kd Cτ') x; the DOB is its discrete 3-state filter; the feedforward acts on the
//!   reference only and does not change the loop.
//!
//! Every joint is analysed as this 1-DOF loop ([`joint_loops`]): the paper's joint as it is
//! (hanging at q = 0, a fixed reference); an arm's joints at every pose the scenario takes them
//! through ([`rule_poses`]: the start and, for a move, the law's equilibria along its path, a
//! push's in contact), each with its link inertia M_ii and its gravity slope there, the coupling
//! left to its DOB ([`ArmJointLoop`] says what is assumed).
//!
//! The closed loop is stable iff every eigenvalue of the augmented transition matrix has |λ| < 1.
//! The delay margin is found by scanning d in steps of T/100 up to 10 T and bisecting the first
//! crossing. The link-pendulum pair (|arg λ| < 2π·3 Hz·T, |λ| > 0.99) is reported separately: with
//! bl = 0 it is slightly unstable under PD+DOB (docs/PHYSICS.md §7), a slow mode the torque loop's
//! margins are not about.

use flexjoint_arm::{ArmModel, ArmWorkspace, ContactPlane};
use flexjoint_common::config::{ArmScenario, Config, ControlMode, TorqueRateSource};
use flexjoint_controller::{DisturbanceObserver, NominalPlant};
use flexjoint_plant_sim::{JointModel, JointState};
use nalgebra::{DMatrix, DVector, Matrix4, RowVector4, SMatrix, Vector3, Vector4};
use num_complex::Complex64;
use std::f64::consts::PI;

/// The result of the analysis of one mode.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopAnalysis {
    /// Control mode analysed.
    pub mode: ControlMode,
    /// Closed-loop eigenvalues without extra delay (z-plane).
    pub poles: Vec<Complex64>,
    /// Largest |λ| of the torque-loop poles (all but the pendulum pair), no extra delay.
    pub torque_loop_radius: f64,
    /// Largest |λ| of the pendulum pair, no extra delay (> 1: the slow pendulum growth).
    pub pendulum_radius: Option<f64>,
    /// Whether the torque loop is stable without extra delay.
    pub stable: bool,
    /// Gain margin [dB]: how much the loop gain at the plant input may rise before the torque loop
    /// goes unstable (exact, from the eigenvalues; None beyond 1000x).
    pub gain_margin_db: Option<f64>,
    /// Phase margin [deg] at the gain crossover.
    pub phase_margin_deg: Option<f64>,
    /// Gain-crossover frequency [Hz].
    pub crossover_hz: Option<f64>,
    /// Largest extra input delay [s] for which the torque loop stays stable (exact, from the
    /// eigenvalues), if the loop is stable without delay and loses stability within 10 periods.
    pub delay_margin_s: Option<f64>,
}

/// Why a configuration cannot be analysed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AnalysisError {
    /// Only τ' from the encoders is a static feedback the analysis models.
    #[error("analyze models torque_rate_source = \"encoders\" only (the filtered difference adds a state)")]
    UnsupportedRateSource,
}

struct Linear {
    a: Matrix4<f64>,
    b: Vector4<f64>,
    c_tau: RowVector4<f64>,
    c_rate: RowVector4<f64>,
}

/// One joint's torque loop as the analysis sees it: the paper's 1-DOF joint and controller of
/// `cfg` (`[joint]`, `[controller]`, `[timing]`), with what gravity does to it at the
/// linearisation point said explicitly.
#[derive(Debug, Clone, Copy)]
pub struct JointLoop<'a> {
    /// The one-joint config: the plant's joint, the controller, the period.
    pub cfg: &'a Config,
    /// ∂g/∂q, the gravity torque's slope at the linearisation point [Nm/rad] (> 0: restoring,
    /// a hanging pendulum's m g l). Replaces the `[joint]` pendulum's m g l cos q.
    pub gravity_stiffness_nm_per_rad: f64,
    /// The desired torque's slope over q [Nm/rad]: an outer loop's gravity compensation
    /// tau_d = g(q) linearised, less an impedance's stiffness (0: a fixed reference, the one-joint
    /// stack).
    pub reference_stiffness_nm_per_rad: f64,
    /// The desired torque's slope over q', negated [Nm s/rad]: an impedance's damping
    /// (tau_d = … − D q'; 0 without one).
    pub reference_damping_nms_per_rad: f64,
    /// The link inertia the plant moves [kg m^2]: the `[joint]`'s own, or for an arm's joint the
    /// inertia it sees at the nominal pose ([`ArmJointLoop`]: M_ii or the articulated one).
    /// The controller's nominal Jn stays `cfg.controller.nominal_link_inertia_kgm2`.
    pub link_inertia_kgm2: f64,
}

impl<'a> JointLoop<'a> {
    /// The one-joint stack: the `[joint]` pendulum hanging at q = 0 (∂g/∂q = m g l), a fixed
    /// reference.
    pub fn one_joint(cfg: &'a Config) -> Self {
        Self {
            cfg,
            gravity_stiffness_nm_per_rad: JointModel::from(&cfg.joint).mgl(),
            reference_stiffness_nm_per_rad: 0.0,
            reference_damping_nms_per_rad: 0.0,
            link_inertia_kgm2: cfg.joint.link_inertia_kgm2,
        }
    }
}

/// The joint model linearised by its own Jacobian, with the loop's gravity slope; the torque
/// outputs from the gradient of eq. (3): tau = Cτ x, tau' = Cτ x' = Cτ A x (the input does not
/// reach tau directly, Cτ B = 0).
fn linear_plant(jl: &JointLoop) -> Linear {
    let joint =
        flexjoint_common::config::JointParams { link_inertia_kgm2: jl.link_inertia_kgm2, ..jl.cfg.joint.clone() };
    let model = JointModel::from(&joint);
    let jac = model.jacobian(&JointState::default());
    let mut a = Matrix4::from_fn(|i, j| jac.df_dx[i][j]);
    // The Jacobian's own (-ks - m g l cos 0) / Jl, with the loop's gravity slope for m g l.
    a[(1, 0)] = (-joint.stiffness_nm_per_rad - jl.gravity_stiffness_nm_per_rad) / joint.link_inertia_kgm2;
    let c_tau = RowVector4::from(model.joint_torque_gradient());
    Linear { a, b: Vector4::from(jac.df_dtau_m), c_tau, c_rate: c_tau * a }
}

/// (e^{A t}, ∫₀ᵗ e^{Aσ} dσ B) by one 5×5 matrix exponential.
fn zoh(l: &Linear, t: f64) -> (Matrix4<f64>, Vector4<f64>) {
    let mut m = SMatrix::<f64, 5, 5>::zeros();
    m.fixed_view_mut::<4, 4>(0, 0).copy_from(&(l.a * t));
    m.fixed_view_mut::<4, 1>(0, 4).copy_from(&(l.b * t));
    let e = m.exp();
    (e.fixed_view::<4, 4>(0, 0).into_owned(), e.fixed_view::<4, 1>(0, 4).into_owned())
}

/// The controller as v = Fx x + Fd xd with DOB state update xd+ = Ad xd + Gx x + Gv v.
struct Law {
    fx: RowVector4<f64>,
    fd: nalgebra::RowVector3<f64>,
    ad: nalgebra::Matrix3<f64>,
    gx: SMatrix<f64, 3, 4>,
    gv: nalgebra::Vector3<f64>,
    dob: bool,
}

fn control_law(jl: &JointLoop, mode: ControlMode, l: &Linear) -> Law {
    let cfg = jl.cfg;
    let c = &cfg.controller;
    // tau_d = r x (r = reference slopes on q and q'); PD on tau_d - tau, no reference rate (as the
    // arm controller: tau_d' = 0); pd+dob+ff adds an tau_d / b. u = -k x.
    let r = RowVector4::new(jl.reference_stiffness_nm_per_rad, -jl.reference_damping_nms_per_rad, 0.0, 0.0);
    let mut k = (l.c_tau - r) * c.kp + l.c_rate * c.kd_s;
    if mode == ControlMode::PdDobFf {
        let nominal = NominalPlant::new(&cfg.joint, c.nominal_link_inertia_kgm2);
        k -= r * (nominal.an / nominal.b);
    }
    if !mode.uses_dob() {
        return Law {
            fx: -k,
            fd: nalgebra::RowVector3::zeros(),
            ad: nalgebra::Matrix3::zeros(),
            gx: SMatrix::zeros(),
            gv: nalgebra::Vector3::zeros(),
            dob: false,
        };
    }
    let nominal = NominalPlant::new(&cfg.joint, c.nominal_link_inertia_kgm2);
    let m =
        DisturbanceObserver::new(nominal, c.q_filter_time_constant_s, cfg.timing.period_s, c.discretisation).matrices();
    // tau_m = (u - Cd xd - D_tau tau) / (1 + D_tau_m)
    let s = 1.0 / (1.0 + m.d_tau_m);
    let fx = (-k - l.c_tau * m.d_tau) * s;
    let fd = -m.cd * s;
    let b_tau = m.bd.column(0).into_owned();
    let b_tm = m.bd.column(1).into_owned();
    Law { fx, fd, ad: m.ad, gx: b_tau * l.c_tau, gv: b_tm, dob: true }
}

/// The closed-loop transition matrix with an extra input delay `delay_s`.
fn closed_loop(jl: &JointLoop, mode: ControlMode, delay_s: f64, input_gain: f64) -> DMatrix<f64> {
    let t = jl.cfg.timing.period_s;
    let l = linear_plant(jl);
    let law = control_law(jl, mode, &l);
    let m = (delay_s / t + 1e-12).floor() as usize;
    let r = (delay_s - m as f64 * t).max(0.0);
    let (phi, _) = zoh(&l, t);
    let (e_late, g_late) = zoh(&l, t - r); // e^{A(T-r)}, ∫₀^{T-r}
    let (_, g_early) = zoh(&l, r);
    // The plant receives input_gain x the command (1 = nominal; the gain margin scales it).
    let gamma0 = g_late * input_gain; // input over the last T - r
    let gamma1 = e_late * g_early * input_gain; // input over the first r, propagated
    // State: x (4), xd (3 if DOB), history h_0 = v_{k-1}, ..., h_m = v_{k-m-1}.
    let nd = if law.dob { 3 } else { 0 };
    let nh = m + 1;
    let n = 4 + nd + nh;
    let mut a = DMatrix::<f64>::zeros(n, n);
    // v_k as a row over the state: Fx x + Fd xd.
    let mut v = DMatrix::<f64>::zeros(1, n);
    for j in 0..4 {
        v[(0, j)] = law.fx[j];
    }
    for j in 0..nd {
        v[(0, 4 + j)] = law.fd[j];
    }
    let hist = |i: usize| 4 + nd + i; // column of v_{k-1-i}
    // x+ = Phi x + Gamma0 v_{k-m} + Gamma1 v_{k-m-1}
    for i in 0..4 {
        for j in 0..4 {
            a[(i, j)] += phi[(i, j)];
        }
        if m == 0 {
            for j in 0..n {
                a[(i, j)] += gamma0[i] * v[(0, j)];
            }
        } else {
            a[(i, hist(m - 1))] += gamma0[i];
        }
        a[(i, hist(m))] += gamma1[i];
    }
    // xd+ = Ad xd + Gx x + Gv v_k (the DOB knows the command it sent)
    for i in 0..nd {
        for j in 0..nd {
            a[(4 + i, 4 + j)] += law.ad[(i, j)];
        }
        for j in 0..4 {
            a[(4 + i, j)] += law.gx[(i, j)];
        }
        for j in 0..n {
            a[(4 + i, j)] += law.gv[i] * v[(0, j)];
        }
    }
    // history shift: h_0+ = v_k, h_i+ = h_{i-1}
    for j in 0..n {
        a[(hist(0), j)] = v[(0, j)];
    }
    for i in 1..nh {
        a[(hist(i), hist(i - 1))] = 1.0;
    }
    a
}

fn is_pendulum(l: &Complex64, t: f64) -> bool {
    l.arg().abs() < 2.0 * PI * 3.0 * t && l.norm() > 0.99
}

fn radii(jl: &JointLoop, mode: ControlMode, delay_s: f64) -> (f64, Option<f64>, Vec<Complex64>) {
    radii_with_gain(jl, mode, delay_s, 1.0)
}

/// Bound on the Schur decomposition's iterations (a well-scaled loop needs a few dozen).
const SCHUR_MAX_ITERATIONS: usize = 10_000;

fn radii_with_gain(jl: &JointLoop, mode: ControlMode, delay_s: f64, gain: f64) -> (f64, Option<f64>, Vec<Complex64>) {
    let t = jl.cfg.timing.period_s;
    let m = closed_loop(jl, mode, delay_s, gain);
    // Gains far out of scale (kp = 1e308) make the matrix non-finite or its Schur iteration never
    // converge (nalgebra's default iterates without bound): such a loop is not shown stable.
    let schur = if m.iter().all(|v| v.is_finite()) {
        nalgebra::linalg::Schur::try_new(m, f64::EPSILON, SCHUR_MAX_ITERATIONS)
    } else {
        None
    };
    let Some(schur) = schur else {
        return (f64::INFINITY, None, Vec::new());
    };
    let poles: Vec<Complex64> = schur.complex_eigenvalues().iter().copied().collect();
    let torque = poles.iter().filter(|p| !is_pendulum(p, t)).map(|p| p.norm()).fold(0.0, f64::max);
    let pendulum = poles.iter().filter(|p| is_pendulum(p, t)).map(|p| p.norm()).reduce(f64::max);
    (torque, pendulum, poles)
}

/// Largest |λ| of the torque-loop poles with an extra input delay [s] (the one-joint stack).
pub fn torque_loop_radius(cfg: &Config, mode: ControlMode, delay_s: f64) -> f64 {
    radii(&JointLoop::one_joint(cfg), mode, delay_s).0
}

/// Analyse the one-joint stack's loop of `mode` with the config's gains and period.
pub fn analyze(cfg: &Config, mode: ControlMode) -> Result<LoopAnalysis, AnalysisError> {
    analyze_loop(&JointLoop::one_joint(cfg), mode)
}

/// Analyse the loop `jl` under `mode`.
pub fn analyze_loop(jl: &JointLoop, mode: ControlMode) -> Result<LoopAnalysis, AnalysisError> {
    let cfg = jl.cfg;
    if cfg.controller.torque_rate_source != TorqueRateSource::Encoders {
        return Err(AnalysisError::UnsupportedRateSource);
    }
    let (torque_loop_radius, pendulum_radius, poles) = radii(jl, mode, 0.0);
    let stable = torque_loop_radius < 1.0;
    let delay_margin_s = if stable { delay_margin_of_stable(jl, mode) } else { None };
    let (phase_margin_deg, crossover_hz) = phase_margin(jl, mode);
    // Gain margin, exactly: the factor on the plant input at which the torque loop loses stability
    // (scan up to 1000x, then bisect).
    let gain_margin_db = if stable {
        let unstable = |k: f64| radii_with_gain(jl, mode, 0.0, k).0 >= 1.0;
        let mut lo = 1.0;
        let mut hi = None;
        let mut k = 1.05;
        while k <= 1000.0 {
            if unstable(k) {
                hi = Some(k);
                break;
            }
            lo = k;
            k *= 1.05;
        }
        hi.map(|mut b| {
            let mut a = lo;
            for _ in 0..40 {
                let mid = 0.5 * (a + b);
                if unstable(mid) { b = mid } else { a = mid }
            }
            20.0 * a.log10()
        })
    } else {
        None
    };
    Ok(LoopAnalysis {
        mode,
        poles,
        torque_loop_radius,
        pendulum_radius,
        stable,
        gain_margin_db,
        phase_margin_deg,
        crossover_hz,
        delay_margin_s,
    })
}

/// The delay margin [s] of a loop stable without delay: scanned in steps of T/100 up to 10 T, the
/// first crossing bisected; None if it keeps its stability over 10 periods.
fn delay_margin_of_stable(jl: &JointLoop, mode: ControlMode) -> Option<f64> {
    let step = jl.cfg.timing.period_s / 100.0;
    let mut lo = 0.0;
    let mut found = None;
    let mut d = step;
    while d <= 10.0 * jl.cfg.timing.period_s + 1e-15 {
        if radii(jl, mode, d).0 >= 1.0 {
            found = Some((lo, d));
            break;
        }
        lo = d;
        d += step;
    }
    found.map(|(mut a, mut b)| {
        for _ in 0..40 {
            let mid = 0.5 * (a + b);
            if radii(jl, mode, mid).0 < 1.0 { a = mid } else { b = mid }
        }
        a
    })
}

/// A joint's stability and delay margin under `mode` over its link inertias
/// ([`ArmJointLoop::loops`]), without the rest of [`analyze_joint`]'s figures: whether every loop
/// is stable without delay, and the smallest delay margin [s] of those that lose stability within
/// 10 periods (None: unstable, or none does).
pub fn joint_delay_margin_s(l: &ArmJointLoop, mode: ControlMode) -> Result<(bool, Option<f64>), AnalysisError> {
    if l.cfg.controller.torque_rate_source != TorqueRateSource::Encoders {
        return Err(AnalysisError::UnsupportedRateSource);
    }
    let mut smallest: Option<f64> = None;
    for (_, jl) in l.loops() {
        if radii(&jl, mode, 0.0).0 >= 1.0 {
            return Ok((false, None));
        }
        if let Some(d) = delay_margin_of_stable(&jl, mode) {
            smallest = Some(smallest.map_or(d, |s| s.min(d)));
        }
    }
    Ok((true, smallest))
}

/// Phase margin and crossover of the loop transfer broken at the plant input,
/// L(z) = -G(z) (zI - Phi)^{-1} Gamma, where the
/// controller maps the plant state to its command through G(z) (the DOB's own feedback of its
/// command closed inside). Scanned on the unit circle up to Nyquist.
fn phase_margin(jl: &JointLoop, mode: ControlMode) -> (Option<f64>, Option<f64>) {
    let t = jl.cfg.timing.period_s;
    let l = linear_plant(jl);
    let law = control_law(jl, mode, &l);
    let (phi, gamma) = zoh(&l, t);
    let c = |x: f64| Complex64::new(x, 0.0);
    let loop_at = |w: f64| -> Option<Complex64> {
        let z = Complex64::from_polar(1.0, w * t);
        let zi_phi = Matrix4::<Complex64>::identity() * z - phi.map(c);
        let p = zi_phi.try_inverse().map(|m| m * gamma.map(c))?;
        let g = if law.dob {
            // xd = (zI - Ad - Gv Fd)^{-1} (Gx + Gv Fx) x ; v = (Fx + Fd xd) x
            let m = nalgebra::Matrix3::<Complex64>::identity() * z - (law.ad + law.gv * law.fd).map(c);
            let rhs = (law.gx + law.gv * law.fx).map(c);
            let xd = m.try_inverse()? * rhs;
            law.fx.map(c) + law.fd.map(c) * xd
        } else {
            law.fx.map(c)
        };
        Some(-(g * p)[(0, 0)])
    };
    let n = 20_000;
    let nyq = PI / t;
    let ws: Vec<f64> = (1..n).map(|i| nyq * (i as f64 / n as f64).powi(2)).collect();
    let vals: Vec<Complex64> = ws.iter().map(|&w| loop_at(w).unwrap_or(Complex64::new(f64::NAN, f64::NAN))).collect();
    // Gain crossings below 10 Hz belong to the link-pendulum resonance (|L| passes 1 around the
    // 1.4 Hz mode); the torque loop's phase margin is the one at the highest gain crossover.
    let (mut pm, mut wc) = (None, None);
    let w_min = 2.0 * PI * 10.0;
    for i in 1..vals.len() {
        let (a, b) = (vals[i - 1], vals[i]);
        if !(a.is_finite() && b.is_finite()) || ws[i] < w_min {
            continue;
        }
        if (a.norm() - 1.0).signum() != (b.norm() - 1.0).signum() {
            let ph = b.arg().to_degrees();
            pm = Some(180.0 + if ph > 0.0 { ph - 360.0 } else { ph });
            wc = Some(ws[i] / (2.0 * PI));
        }
    }
    (pm, wc)
}

/// Which link inertia an arm joint's loop is analysed with (docs/ARM.md §10): the two ends of
/// what its neighbours do to it. The rule and `analyze` take the worse of the two.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkInertia {
    /// M_ii: the other joints held (stiff neighbours), what a fast torque loop sees against the
    /// neighbours' heavy motors behind their springs.
    Held,
    /// 1/(M⁻¹)_ii: the other joints free (soft neighbours: torque-controlled joints under a soft
    /// impedance), the inertia left to joint i when they give way, M_ii − the coupling; what an
    /// impedance's outer loop sees (a stiff K_ii against it).
    Articulated,
}

impl LinkInertia {
    /// The name `analyze` and the rule's messages use.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Held => "held",
            Self::Articulated => "articulated",
        }
    }
}

/// One joint as the paper's 1-DOF loop: the paper's joint itself ([`joint_loops`]), or one joint
/// of an `[arm]` at one of the poses the rule checks ([`rule_poses`]: the scenario's start, poses
/// along a move, in contact with the plane).
///
/// The choices (docs/ARM.md §10):
/// - link inertia: both ends of the coupling ([`LinkInertia`]): M_ii(q), the inertia joint i
///   moves with the others held, and the articulated 1/(M⁻¹)_ii, with the others free; the rest
///   of the coupling (the off-diagonal M_ij's dynamics, Coriolis) is this joint's DOB's
///   disturbance and the analysis leaves it out. [`ArmJointLoop::loops`] gives both; the rule
///   holds on each;
/// - the DOB's nominal inertia Jn: the controller's (`nominal_link_inertia_kgm2`, default M_ii at
///   the start, which the controller keeps whatever the pose);
/// - gravity: its slope ∂g_i/∂q_i at q enters the link as a spring, and the controller's
///   gravity compensation tau_d,i = g_i(q) linearised feeds the same slope into the reference.
///   The two cancel in the outer loop as far as the torque loop tracks; what is left shows in
///   the link-pendulum pair (under PD, whose torque gain is below 1 at DC, a residual spring);
/// - an impedance (`hold`, `joint-move`, `cartesian-*`): its joint-space stiffness K_ii at q (the
///   slope of the law's torque at rest, which in contact includes its force's geometric stiffness
///   ∂Jᵀ/∂q_i F) and its damping D_ii (`Impedance::joint_space_gains`) in the reference too,
///   tau_d,i = g_i(q) − K_ii q_i − D_ii q'_i, so its outer loop is judged with the torque loop;
/// - in contact the pose is the equilibrium against the plane and the law's force is there, but
///   the plane itself is not a spring on each link: its stiffness is one constraint at the tip
///   that the other joints share, which a per-joint k (n·J_v,i)² misjudges (it refused pushes
///   that the simulation runs stably: docs/ARM.md §10). Like the rest of the coupling, it is left
///   to each joint's DOB.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmJointLoop {
    /// The joint's URDF name.
    pub name: String,
    /// The joint's index (0-based).
    pub joint: usize,
    /// The pose the loop is linearised at ([`RulePose::what`]; [`START_POSE`] for the start).
    pub pose: String,
    /// The joint as a one-joint config (`Config::arm_joint_config`): plant Jl = M_ii, the
    /// controller's gains and Jn.
    pub cfg: Config,
    /// ∂g_i/∂q_i at the pose [Nm/rad] (> 0: restoring), by a central difference of the RNEA
    /// gravity torques (h = 1e-6 rad); the paper's joint: m g l, hanging at q = 0.
    pub gravity_stiffness_nm_per_rad: f64,
    /// Whether the controller's gravity compensation feeds the same slope into the reference (an
    /// arm; the paper's joint follows a fixed reference).
    pub compensated: bool,
    /// 1/(M⁻¹)_ii at the pose [kg m^2] (≤ M_ii; the paper's joint: its own inertia).
    pub articulated_inertia_kgm2: f64,
    /// The impedance's joint-space stiffness K_ii at the pose [Nm/rad] (0: none).
    pub impedance_stiffness_nm_per_rad: f64,
    /// The impedance's joint-space damping D_ii at the pose [Nm s/rad] (0: none).
    pub impedance_damping_nms_per_rad: f64,
}

impl ArmJointLoop {
    /// The loop the analysis solves with the link inertia `inertia`: gravity slope in the link
    /// and, compensated, in the reference, with the impedance.
    pub fn as_loop_with(&self, inertia: LinkInertia) -> JointLoop<'_> {
        let gravity = if self.compensated { self.gravity_stiffness_nm_per_rad } else { 0.0 };
        JointLoop {
            cfg: &self.cfg,
            gravity_stiffness_nm_per_rad: self.gravity_stiffness_nm_per_rad,
            reference_stiffness_nm_per_rad: gravity - self.impedance_stiffness_nm_per_rad,
            reference_damping_nms_per_rad: self.impedance_damping_nms_per_rad,
            link_inertia_kgm2: match inertia {
                LinkInertia::Held => self.link_inertia_kgm2(),
                LinkInertia::Articulated => self.articulated_inertia_kgm2,
            },
        }
    }

    /// The loop with M_ii ([`LinkInertia::Held`]).
    pub fn as_loop(&self) -> JointLoop<'_> {
        self.as_loop_with(LinkInertia::Held)
    }

    /// The loops the rule checks: M_ii, and the articulated inertia where it differs (a joint
    /// with coupling; not the paper's joint, not a one-joint arm).
    pub fn loops(&self) -> impl Iterator<Item = (LinkInertia, JointLoop<'_>)> {
        std::iter::once(LinkInertia::Held)
            .chain(self.coupled().then_some(LinkInertia::Articulated))
            .map(|m| (m, self.as_loop_with(m)))
    }

    /// Whether the neighbours change the inertia this joint sees (its articulated inertia below
    /// M_ii): false for the paper's joint and a one-joint arm.
    pub fn coupled(&self) -> bool {
        self.articulated_inertia_kgm2 < self.link_inertia_kgm2() * (1.0 - 1e-9)
    }

    /// M_ii at the nominal pose [kg m^2].
    pub fn link_inertia_kgm2(&self) -> f64 {
        self.cfg.joint.link_inertia_kgm2
    }

    /// The DOB's nominal link inertia Jn [kg m^2].
    pub fn nominal_link_inertia_kgm2(&self) -> f64 {
        self.cfg.controller.nominal_link_inertia_kgm2
    }
}

/// The name of the scenario's start pose ([`RulePose::what`]).
pub const START_POSE: &str = "the start";

/// The fractions of a move's path the rule checks the law's equilibrium at (the start is the
/// first pose anyway).
const MOVE_FRACTIONS: [f64; 4] = [0.25, 0.5, 0.75, 1.0];

/// A pose the stability rule linearises an arm's loops at ([`rule_poses`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RulePose {
    /// What it is, for messages: [`START_POSE`], "the move at 50 %", "the move's end, in contact".
    pub what: String,
    /// The link angles [rad].
    pub q_rad: Vec<f64>,
    /// The fraction of the move's path the references are at (0: the start, 1: the target).
    pub move_fraction: f64,
    /// In contact: the plane's force on the tip [N] (root frame).
    pub contact_force_n: Option<[f64; 3]>,
}

/// Why the law's equilibrium along a move was not found ([`rule_poses`]).
fn no_equilibrium(what: &str, residual_nm: f64) -> UnsafeLoop {
    UnsafeLoop::NotAnalysable(format!(
        "the impedance's equilibrium at {what} was not found (residual {residual_nm:.2e} Nm after {EQUILIBRIUM_ITERATIONS} Newton steps): the move's target may be out of the arm's reach"
    ))
}

/// Newton steps allowed to find one equilibrium.
const EQUILIBRIUM_ITERATIONS: usize = 60;

/// The poses the stability rule checks an arm at (docs/ARM.md §10): the scenario's start (the
/// nominal pose) and, for a move, the law's equilibrium with its references at 25, 50, 75 and
/// 100 % of the path — for a Cartesian move into a `[plant.contact]` plane, the equilibrium of the
/// law against the plane (the push's steady contact). An equilibrium is where the impedance's
/// torque at rest (gravity compensated exactly) balances the plane's force on the tip, found by
/// Newton steps with a numerical Jacobian from the previous pose; for a 7-joint arm the law's null
/// space decides the elbow, as it does in the run. Not found (a target out of reach): refused as
/// not analysable.
pub fn rule_poses(cfg: &Config, model: &ArmModel) -> Result<Vec<RulePose>, UnsafeLoop> {
    let q0 = cfg.nominal_pose_rad();
    let mut poses =
        vec![RulePose { what: START_POSE.to_owned(), q_rad: q0.clone(), move_fraction: 0.0, contact_force_n: None }];
    let moves = matches!(cfg.scenario.arm_scenario, ArmScenario::JointMove | ArmScenario::CartesianMove);
    let Some(law) = flexjoint_controller::Impedance::new(cfg, model).filter(|_| moves) else {
        return Ok(poses);
    };
    let plane = (cfg.plant.contact.as_ref())
        .map(ContactPlane::from_params)
        .transpose()
        .map_err(|e| UnsafeLoop::NotAnalysable(format!("plant.contact: {e}")))?;
    let n = model.dof();
    let mut ws = model.workspace();
    // The torque on the arm at rest: the law's plus the plane's on the tip.
    let mut residual = |q: &[f64], s: f64| -> (Vec<f64>, Option<Vector3<f64>>) {
        let mut r = law.rest_torques(model, &q0, q, s);
        let force = plane.as_ref().and_then(|p| {
            let (tip, j) = model.tip_jacobian(&mut ws, q);
            let f = p.force_n(&tip.pos, &Vector3::zeros());
            for (i, r) in r.iter_mut().enumerate() {
                *r += (0..3).map(|k| j[(k, i)] * f[k]).sum::<f64>();
            }
            (p.penetration_m(&tip.pos) > 0.0).then_some(f)
        });
        (r, force)
    };
    let mut q = q0.clone();
    for s in MOVE_FRACTIONS {
        let what = if s == 1.0 { "the move's end".to_owned() } else { format!("the move at {:.0} %", s * 100.0) };
        let norm = |r: &[f64]| r.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let (mut r, mut force) = residual(&q, s);
        let mut iterations = 0;
        while norm(&r) > EQUILIBRIUM_TOLERANCE_NM {
            if iterations == EQUILIBRIUM_ITERATIONS {
                return Err(no_equilibrium(&what, norm(&r)));
            }
            iterations += 1;
            // Newton: dr/dq by central differences, its pseudo-inverse (a free null space is
            // singular), the step halved until the residual falls (the plane's force has a kink).
            // h = 1e-5 rad: well above the law's ~1e-8 rad orientation-error precision
            // (`arm_joint_loops_at`), well below the curvature's scale.
            let h = 1e-5;
            let mut jac = DMatrix::zeros(n, n);
            for c in 0..n {
                let (mut qp, mut qm) = (q.clone(), q.clone());
                qp[c] += h;
                qm[c] -= h;
                let (rp, rm) = (residual(&qp, s).0, residual(&qm, s).0);
                for k in 0..n {
                    jac[(k, c)] = (rp[k] - rm[k]) / (2.0 * h);
                }
            }
            let Ok(pinv) = jac.pseudo_inverse(1e-9) else {
                return Err(no_equilibrium(&what, norm(&r)));
            };
            let step = -(pinv * DVector::from_column_slice(&r));
            let mut scale = 1.0;
            loop {
                let trial: Vec<f64> = q.iter().zip(step.iter()).map(|(q, d)| q + scale * d).collect();
                let (rt, ft) = residual(&trial, s);
                if norm(&rt) < norm(&r) || scale < 1e-3 {
                    (q, r, force) = (trial, rt, ft);
                    break;
                }
                scale *= 0.5;
            }
        }
        let what = if force.is_some() { format!("{what}, in contact") } else { what };
        poses.push(RulePose {
            what,
            q_rad: q.clone(),
            move_fraction: s,
            contact_force_n: force.map(|f| [f.x, f.y, f.z]),
        });
    }
    Ok(poses)
}

/// The residual torque [Nm] at which a pose counts as the law's equilibrium.
const EQUILIBRIUM_TOLERANCE_NM: f64 = 1e-6;

/// Every joint of `cfg`'s `[arm]` as its 1-DOF loop at the nominal pose, `model` being the arm's
/// rigid-body model (`crate::setup::load_arm`, gravity set). Panics if `cfg` has no `[arm]` or
/// `model` another joint count (`load_arm` checks both).
pub fn arm_joint_loops(cfg: &Config, model: &ArmModel) -> Vec<ArmJointLoop> {
    let start = RulePose {
        what: START_POSE.to_owned(),
        q_rad: cfg.nominal_pose_rad(),
        move_fraction: 0.0,
        contact_force_n: None,
    };
    arm_joint_loops_at(cfg, model, &start)
}

/// A torque function of the link angles: (workspace, q [rad], out [Nm]).
type TorquesAt<'a> = dyn FnMut(&mut ArmWorkspace, &[f64], &mut [f64]) + 'a;

/// Every joint of `cfg`'s `[arm]` as its 1-DOF loop at `pose` (one of [`rule_poses`]), the law's
/// gains those of the run (its damping from the start) linearised there. Panics as
/// [`arm_joint_loops`].
pub fn arm_joint_loops_at(cfg: &Config, model: &ArmModel, pose: &RulePose) -> Vec<ArmJointLoop> {
    let arm = cfg.arm.as_ref().expect("arm_joint_loops needs a config with [arm]");
    let n = model.dof();
    assert_eq!(n, arm.joints.len(), "the model and [[arm.joint]] disagree on the joint count");
    let (q0, q_at) = (cfg.nominal_pose_rad(), pose.q_rad.clone());
    let mut ws = model.workspace();
    // The DOB's Jn is the start's M_ii whatever the pose (the controller's, computed once).
    let jn_start = flexjoint_controller::arm::nominal_link_inertias_kgm2(cfg, model);
    let m_at = model.mass_matrix(&mut ws, &q_at).clone();
    // M is symmetric positive definite for a valid model; a singular one (massless links) leaves
    // the articulated inertia at M_ii.
    let m_inv = m_at.clone().cholesky().map(|c| c.inverse());
    // A slope at the pose by a central difference of a torque function, joint by joint, step h.
    let mut slopes = |h: f64, torques: &mut TorquesAt| -> Vec<f64> {
        let (mut plus, mut minus, mut q) = (vec![0.0; n], vec![0.0; n], q_at.clone());
        (0..n)
            .map(|i| {
                q[i] = q_at[i] + h;
                torques(&mut ws, &q, &mut plus);
                q[i] = q_at[i] - h;
                torques(&mut ws, &q, &mut minus);
                q[i] = q_at[i];
                (plus[i] - minus[i]) / (2.0 * h)
            })
            .collect()
    };
    let gravity = slopes(1e-6, &mut |ws, q, g| model.gravity_torques(ws, q, g));
    // The law's stiffness: the slope of its torque at rest (its force's geometric stiffness in
    // it), its damping from `joint_space_gains` (None unless the scenario is an impedance one).
    let (k_imp, d_imp) = match flexjoint_controller::Impedance::new(cfg, model) {
        Some(law) => {
            // h = 1e-4 rad: the law's orientation error (nalgebra's rotation vector, an acos of the
            // trace) is exact to ~1e-8 rad only, which a step of 1e-6 rad would turn into a
            // stiffness off by ~1e-3 Nm/rad (the law's curvature costs ~1e-8 relative at 1e-4).
            let k =
                slopes(1e-4, &mut |_, q, t| t.copy_from_slice(&law.rest_torques(model, &q0, q, pose.move_fraction)));
            (k.iter().map(|k| -k).collect(), law.joint_space_gains(model, &q_at).1)
        }
        None => (vec![0.0; n], vec![0.0; n]),
    };
    (0..n)
        .map(|i| {
            let jl = m_at[(i, i)];
            let articulated = m_inv.as_ref().map_or(jl, |mi| (1.0 / mi[(i, i)]).min(jl));
            ArmJointLoop {
                name: model.joints()[i].name.clone(),
                joint: i,
                pose: pose.what.clone(),
                cfg: cfg.arm_joint_config(i, jl, jn_start[i]),
                gravity_stiffness_nm_per_rad: gravity[i],
                compensated: true,
                articulated_inertia_kgm2: articulated,
                impedance_stiffness_nm_per_rad: k_imp[i],
                impedance_damping_nms_per_rad: d_imp[i],
            }
        })
        .collect()
}

/// Every joint of `cfg` as its 1-DOF loop at every pose the rule checks: the paper's joint hanging
/// at q = 0 with a fixed reference ([`JointLoop::one_joint`]), or each joint of an `[arm]` at each
/// of [`rule_poses`] (the start's first, pose by pose; its URDF is loaded here).
pub fn joint_loops(cfg: &Config) -> Result<Vec<ArmJointLoop>, crate::SetupError> {
    Ok(match &cfg.arm {
        None => joint_loops_of(cfg, None)?,
        Some(_) => joint_loops_of(cfg, Some(&crate::setup::load_arm(cfg)?.0))?,
    })
}

/// [`joint_loops`] with the arm's model already loaded (`None` for the paper's joint): what a
/// controller checks a live change with, without reading its URDF again. Panics if `cfg` has an
/// `[arm]` and `arm` is `None` or of another joint count.
pub fn joint_loops_of(cfg: &Config, arm: Option<&ArmModel>) -> Result<Vec<ArmJointLoop>, UnsafeLoop> {
    Ok(match arm {
        None if cfg.arm.is_none() => vec![ArmJointLoop {
            name: "joint".to_owned(),
            joint: 0,
            pose: START_POSE.to_owned(),
            cfg: cfg.clone(),
            gravity_stiffness_nm_per_rad: JointLoop::one_joint(cfg).gravity_stiffness_nm_per_rad,
            compensated: false,
            articulated_inertia_kgm2: cfg.joint.link_inertia_kgm2,
            impedance_stiffness_nm_per_rad: 0.0,
            impedance_damping_nms_per_rad: 0.0,
        }],
        None => panic!("joint_loops_of: an [arm] config needs its model"),
        Some(model) => arm_joint_loops_at_poses(cfg, model, &rule_poses(cfg, model)?),
    })
}

/// Every joint of `cfg`'s `[arm]` at each of `poses` (pose by pose): [`joint_loops_of`] with the
/// poses already found. What the controller's companion checks a live change with: a change of
/// the torque loops' gains or mode moves none of [`rule_poses`] (they are the impedance's
/// equilibria), so it finds them once. Panics as [`arm_joint_loops`].
pub fn arm_joint_loops_at_poses(cfg: &Config, model: &ArmModel, poses: &[RulePose]) -> Vec<ArmJointLoop> {
    poses.iter().flat_map(|p| arm_joint_loops_at(cfg, model, p)).collect()
}

/// Analyse `l` under `mode` with each of its link inertias ([`ArmJointLoop::loops`]) and return
/// the worse: an unstable loop before a stable one (the larger radius first), then the smaller
/// delay margin (a stable loop without one within 10 periods counts as the larger).
pub fn analyze_joint(l: &ArmJointLoop, mode: ControlMode) -> Result<(LinkInertia, LoopAnalysis), AnalysisError> {
    let mut worst: Option<(LinkInertia, LoopAnalysis)> = None;
    for (inertia, jl) in l.loops() {
        let a = analyze_loop(&jl, mode)?;
        let worse = match &worst {
            None => true,
            Some((_, w)) => match (a.stable, w.stable) {
                (false, true) => true,
                (false, false) => a.torque_loop_radius > w.torque_loop_radius,
                (true, false) => false,
                (true, true) => a.delay_margin_s.unwrap_or(f64::INFINITY) < w.delay_margin_s.unwrap_or(f64::INFINITY),
            },
        };
        if worse {
            worst = Some((inertia, a));
        }
    }
    Ok(worst.expect("a joint has at least its held loop"))
}

/// The stack's delay margin in its configured mode [s]: the smallest of its joints' (the paper's
/// joint: its own). None when a loop is unstable without delay, keeps its stability over 10
/// periods, or cannot be analysed (a rate source the analysis does not model, an arm whose URDF
/// does not load).
pub fn stack_delay_margin_s(cfg: &Config) -> Option<f64> {
    let mode = cfg.controller.mode;
    let mut smallest: Option<f64> = None;
    for l in joint_loops(cfg).ok()? {
        let d = joint_delay_margin_s(&l, mode).ok()?.1?;
        smallest = Some(smallest.map_or(d, |s| s.min(d)));
    }
    smallest
}

/// Why gains may not move the joints (issue #25): the rule every controller's gains must meet
/// before they are used — at the start of a controller (the config file) and for every live change
/// (`flexjoint param`, the live view, Zenoh), which all go through the controller's companion.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum UnsafeLoop {
    /// The linearised torque loop is unstable with no delay at all.
    #[error("{joint}: the torque loop is unstable under {mode} (largest |pole| {radius:.3} >= 1 at zero loop delay)")]
    Unstable {
        /// The joint's name (`joint` for the paper's one).
        joint: String,
        /// The control mode.
        mode: ControlMode,
        /// Largest |λ| of the torque-loop poles.
        radius: f64,
    },
    /// Stable, but the delay margin is below what the loop must tolerate.
    #[error(
        "{joint}: the torque loop under {mode} is stable only up to {margin_us:.0} us of loop delay, below the {required_us:.0} us required ({why})"
    )]
    MarginTooSmall {
        /// The joint's name.
        joint: String,
        /// The control mode.
        mode: ControlMode,
        /// Its delay margin [µs].
        margin_us: f64,
        /// The delay it must tolerate [µs].
        required_us: f64,
        /// Where that requirement comes from (the configured floor, the measured loop delay).
        why: String,
    },
    /// The analysis does not model this config, so the rule cannot be shown to hold.
    #[error("the loop cannot be checked for stability: {0}")]
    NotAnalysable(String),
}

/// Check the stability rule on every joint loop `loops` of a config run in `mode`: each torque
/// loop, with each of its link inertias ([`ArmJointLoop::loops`]), stable, and stable for every
/// loop delay up to `required_delay_s` (scanned from 0 in steps of T/100, or of a 200th of the
/// requirement if that is coarser, so a loop that loses stability below it is found; the margin
/// reported is bisected). `why` says where the requirement comes from, for the message. Cost: one
/// eigenvalue problem per step, joint and inertia (BENCHMARKS.md); the controller runs it off its
/// real-time thread.
pub fn check_loops(
    loops: &[ArmJointLoop],
    mode: ControlMode,
    required_delay_s: f64,
    why: &str,
) -> Result<(), UnsafeLoop> {
    for (l, inertia, jl) in loops.iter().flat_map(|l| l.loops().map(move |(m, jl)| (l, m, jl))) {
        // The pose and the articulated loop are named in the message; the held one at the start
        // is the joint's own.
        let at = if l.pose == START_POSE { String::new() } else { format!(" at {}", l.pose) };
        let joint = match inertia {
            LinkInertia::Held => format!("{}{at}", l.name),
            LinkInertia::Articulated => {
                format!(
                    "{}{at} (its neighbours free: articulated inertia {:.4} kg m^2)",
                    l.name, l.articulated_inertia_kgm2
                )
            }
        };
        if jl.cfg.controller.torque_rate_source != TorqueRateSource::Encoders {
            return Err(UnsafeLoop::NotAnalysable(AnalysisError::UnsupportedRateSource.to_string()));
        }
        let (r0, _, _) = radii(&jl, mode, 0.0);
        // (NaN counts as unstable)
        let stable = |r: f64| r < 1.0;
        if !stable(r0) {
            return Err(UnsafeLoop::Unstable { joint, mode, radius: r0 });
        }
        // T/100 as `analyze` scans, at most 200 steps (a requirement of many periods, a fast loop).
        let step = (jl.cfg.timing.period_s / 100.0).max(required_delay_s / 200.0);
        let (mut lo, mut d) = (0.0, step.min(required_delay_s));
        while lo < required_delay_s {
            if !stable(radii(&jl, mode, d).0) {
                let (mut a, mut b) = (lo, d);
                for _ in 0..40 {
                    let mid = 0.5 * (a + b);
                    if radii(&jl, mode, mid).0 < 1.0 { a = mid } else { b = mid }
                }
                return Err(UnsafeLoop::MarginTooSmall {
                    joint,
                    mode,
                    margin_us: a * 1e6,
                    required_us: required_delay_s * 1e6,
                    why: why.to_owned(),
                });
            }
            lo = d;
            d = (d + step).min(required_delay_s);
        }
    }
    Ok(())
}

/// The stability rule for `cfg` as a config file gives it: every joint's loop stable with a delay
/// margin of at least `controller.min_delay_margin_s`. Nothing to check when no control law runs
/// (an arm's `free` scenario).
pub fn check_config_stability(cfg: &Config) -> Result<(), crate::SetupError> {
    if !cfg.runs_control_law() {
        return Ok(());
    }
    let loops = joint_loops(cfg)?;
    let floor = cfg.controller.min_delay_margin_s;
    check_loops(&loops, cfg.controller.mode, floor, "controller.min_delay_margin_s").map_err(Into::into)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(mode: ControlMode) -> Config {
        let mut c = Config::default();
        c.controller.mode = mode;
        c
    }

    #[test]
    fn default_gains_are_stable_and_kd_zero_is_not() {
        for mode in [ControlMode::Pd, ControlMode::PdDob] {
            let a = analyze(&cfg(mode), mode).unwrap();
            assert!(a.stable, "{mode}: radius {}", a.torque_loop_radius);
            let mut c = cfg(mode);
            c.controller.kd_s = 0.0;
            assert!(!analyze(&c, mode).unwrap().stable, "{mode}: Kd = 0 must be unstable");
        }
    }

    #[test]
    fn one_full_period_of_delay_is_unstable() {
        for mode in [ControlMode::Pd, ControlMode::PdDob] {
            let c = cfg(mode);
            assert!(torque_loop_radius(&c, mode, c.timing.period_s) > 1.0, "{mode}");
            let dm = analyze(&c, mode).unwrap().delay_margin_s.unwrap();
            assert!(dm > 0.0 && dm < c.timing.period_s, "{mode}: delay margin {dm}");
        }
    }

    #[test]
    fn pendulum_pair_is_found_and_grows_under_pd_dob_without_link_damping() {
        let a = analyze(&cfg(ControlMode::PdDob), ControlMode::PdDob).unwrap();
        let r = a.pendulum_radius.expect("a pendulum pair");
        // x1.45 per 10 s (10 000 periods) measured in simulate: |λ| = 1.45^(1/10000) = 1.0000372.
        let per_10s = r.powi(10_000);
        assert!(per_10s > 1.2 && per_10s < 1.7, "pendulum growth per 10 s from the poles: {per_10s}");
        let mut damped = cfg(ControlMode::PdDob);
        damped.joint.link_damping_nms_per_rad = 0.02;
        let r2 = analyze(&damped, ControlMode::PdDob).unwrap().pendulum_radius.unwrap();
        assert!(r2 < 1.0, "bl = 0.02 damps it: {r2}");
    }

    #[test]
    fn the_stability_rule_passes_the_shipped_gains_and_refuses_unstable_ones() {
        let c = Config::default();
        check_config_stability(&c).unwrap();
        for (what, edit) in [
            ("kp = 1e308", (|c: &mut Config| c.controller.kp = 1e308) as fn(&mut Config)),
            ("kd = 0", |c: &mut Config| c.controller.kd_s = 0.0),
        ] {
            let mut bad = Config::default();
            edit(&mut bad);
            match check_config_stability(&bad) {
                Err(crate::SetupError::UnsafeLoop(UnsafeLoop::Unstable { joint, radius, .. })) => {
                    assert_eq!(joint, "joint");
                    assert!(radius >= 1.0, "{what}: {radius}");
                }
                other => panic!("{what}: {other:?}"),
            }
        }
        let mut filtered = Config::default();
        filtered.controller.torque_rate_source = TorqueRateSource::FilteredDifference;
        assert!(matches!(
            check_config_stability(&filtered),
            Err(crate::SetupError::UnsafeLoop(UnsafeLoop::NotAnalysable(_)))
        ));
    }

    /// The rule's margin is the analysis's: asked for more delay than the loop tolerates, it names
    /// the delay margin `analyze` finds (bisected the same way) and the requirement; asked for a
    /// little less, it passes.
    #[test]
    fn the_stability_rule_refuses_a_margin_below_the_requirement_with_the_figures() {
        for mode in [ControlMode::Pd, ControlMode::PdDob] {
            let c = cfg(mode);
            let margin_s = analyze(&c, mode).unwrap().delay_margin_s.unwrap();
            let loops = joint_loops(&c).unwrap();
            assert_eq!(loops[0].loops().count(), 1, "the paper's joint has no neighbour: one loop");
            check_loops(&loops, mode, 0.99 * margin_s, "test").unwrap();
            match check_loops(&loops, mode, 1.01 * margin_s, "test") {
                Err(UnsafeLoop::MarginTooSmall { margin_us, required_us, why, .. }) => {
                    assert!((margin_us - margin_s * 1e6).abs() < 0.01, "{mode}: {margin_us} vs {}", margin_s * 1e6);
                    assert!((required_us - 1.01 * margin_s * 1e6).abs() < 1e-6);
                    assert_eq!(why, "test");
                }
                other => panic!("{mode}: {other:?}"),
            }
        }
    }

    fn preset(name: &str) -> Config {
        Config::from_file(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config").join(name)).unwrap()
    }

    /// The law's stiffness at a pose is the slope of its torque at rest, by a central difference
    /// ([`arm_joint_loops_at`]); at the start, out of contact, its force is zero and the slope is
    /// the law linearised analytically (`Impedance::joint_space_gains`: diag(Jᵀ K J + P K_n)).
    #[test]
    fn the_laws_numerical_stiffness_is_its_analytic_one_at_the_start() {
        let c = preset("panda.toml");
        let model = crate::setup::load_arm(&c).unwrap().0;
        let law = flexjoint_controller::Impedance::new(&c, &model).unwrap();
        let (k, _) = law.joint_space_gains(&model, &c.nominal_pose_rad());
        for (l, k) in arm_joint_loops(&c, &model).iter().zip(k) {
            let rel = (l.impedance_stiffness_nm_per_rad - k).abs() / k;
            assert!(rel < 1e-6, "{}: {} against {k} Nm/rad", l.name, l.impedance_stiffness_nm_per_rad);
        }
    }

    /// A joint move's poses are its references: the joint law's equilibrium at rest is q_ref, at
    /// 25, 50, 75 and 100 % of the straight line from the start to the target.
    #[test]
    fn a_joint_moves_poses_are_its_references_along_the_path() {
        let mut c = preset("two-link.toml");
        c.scenario.arm_scenario = ArmScenario::JointMove;
        c.scenario.target_link_angles_rad = vec![0.4, -1.2];
        for j in &mut c.arm.as_mut().unwrap().joints {
            j.impedance_stiffness_nm_per_rad = Some(200.0);
        }
        let model = crate::setup::load_arm(&c).unwrap().0;
        let poses = rule_poses(&c, &model).unwrap();
        assert_eq!(poses.len(), 5);
        for (p, s) in poses.iter().zip([0.0, 0.25, 0.5, 0.75, 1.0]) {
            assert_eq!(p.move_fraction, s);
            for (q, t) in p.q_rad.iter().zip([0.4 * s, -1.2 * s]) {
                assert!((q - t).abs() < 1e-9, "{}: {q} against {t}", p.what);
            }
        }
        // A hold has one pose: the start.
        c.scenario.arm_scenario = ArmScenario::Hold;
        assert_eq!(rule_poses(&c, &model).unwrap().len(), 1);
        // One joint (the two-link arm cut at its first link) is the same rule: N = 1.
        c.scenario.arm_scenario = ArmScenario::JointMove;
        c.scenario.initial_link_angles_rad = vec![0.1];
        c.scenario.target_link_angles_rad = vec![0.5];
        let arm = c.arm.as_mut().unwrap();
        (arm.tip_link, arm.joints) = ("link1".to_owned(), arm.joints[..1].to_vec());
        let one = crate::setup::load_arm(&c).unwrap().0;
        assert_eq!(one.dof(), 1);
        let poses = rule_poses(&c, &one).unwrap();
        let q: Vec<f64> = poses.iter().map(|p| p.q_rad[0]).collect();
        for (q, s) in q.iter().zip([0.0, 0.25, 0.5, 0.75, 1.0]) {
            assert!((q - (0.1 + 0.4 * s)).abs() < 1e-9, "{q:?}");
        }
        assert_eq!(joint_loops(&c).unwrap().len(), 5, "one joint at five poses");
    }

    /// An arm's joints are checked with the model read once ([`joint_loops_of`]) exactly as
    /// [`joint_loops`] reads it; the shipped presets pass.
    #[test]
    fn the_stability_rule_checks_every_joint_of_the_shipped_arms() {
        for preset in ["panda", "two-link", "chain20"] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../config/{preset}.toml"));
            let c = Config::from_file(&path).unwrap();
            let model = crate::setup::load_arm(&c).unwrap().0;
            assert_eq!(joint_loops_of(&c, Some(&model)).unwrap(), joint_loops(&c).unwrap(), "{preset}");
            check_config_stability(&c).unwrap_or_else(|e| panic!("{preset}: {e}"));
        }
    }
}
