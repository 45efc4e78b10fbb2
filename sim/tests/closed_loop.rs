//! Closed-loop facts checked against analytic predictions (never against the code's own output).

use flexjoint_common::config::{Config, ControlMode, Reference};
use flexjoint_controller::{NominalPlant, QFilter};
use flexjoint_sim::simulate;
use num_complex::Complex64;

fn cfg(mode: ControlMode) -> Config {
    let mut c = Config::default();
    c.controller.mode = mode;
    c
}

/// A config whose link-pendulum swing dies out (bl above the 0.016 threshold), without the sine.
fn settling(mode: ControlMode) -> Config {
    let mut c = cfg(mode);
    c.joint.link_damping_nms_per_rad = 0.2;
    c.disturbance.amplitude = 0.0;
    c.scenario.duration_s = 20.0;
    c
}

fn ss_err(c: &Config) -> f64 {
    let r = simulate(c).unwrap();
    assert!(r.safety_stop.is_none(), "{:?}", r.safety_stop);
    r.metrics.ss_err.unwrap()
}

#[test]
fn pd_dob_step_offset_is_the_nominal_plant_dc_error() {
    // With the DOB the loop behaves as Pn = b/(s^2 + an): e_ss = an / (an + Kp b) tau_d.
    let c = settling(ControlMode::PdDob);
    let p = NominalPlant::new(&c.joint, c.controller.nominal_link_inertia_kgm2);
    let expected = p.an / (p.an + c.controller.kp * p.b) * c.scenario.step_nm;
    let got = ss_err(&c);
    assert!((got - expected).abs() < 2e-3 * expected, "ss_err {got} vs an/(an + Kp b) tau_d = {expected}");
}

#[test]
fn dob_rejects_a_constant_disturbance_and_a_10_percent_inertia_error() {
    // Reference: the nominal-plant offset. A constant 5 Nm motor load, and Jl = Jln exactly vs the
    // paper's 10 % error, leave the PD+DOB steady state where it is; PD alone moves by the load.
    let base = settling(ControlMode::PdDob);
    let e0 = ss_err(&base);
    let mut loaded = base.clone();
    loaded.disturbance.offset = 5.0;
    let mut exact_inertia = base.clone();
    exact_inertia.joint.link_inertia_kgm2 = base.controller.nominal_link_inertia_kgm2;
    for (what, c) in [("constant load", &loaded), ("Jl = Jln", &exact_inertia)] {
        let e = ss_err(c);
        assert!((e - e0).abs() < 1e-3 * e0.abs(), "{what}: ss_err {e} vs {e0}");
    }
    // The same load moves PD's steady state: tau/n + rho = Kp (tau_d - tau) at rest, so
    // e changes by rho / (Kp + 1/n) ~ 5 Nm: the test above can fail.
    let pd = settling(ControlMode::Pd);
    let mut pd_loaded = pd.clone();
    pd_loaded.disturbance.offset = 5.0;
    let shift = ss_err(&pd_loaded) - ss_err(&pd);
    let expected_shift = 5.0 / (pd.controller.kp + 1.0 / pd.joint.gear_ratio);
    assert!((shift - expected_shift).abs() < 0.02 * expected_shift, "PD shift {shift} vs {expected_shift}");
}

#[test]
fn feedforward_removes_the_pd_dob_offset() {
    let e = ss_err(&settling(ControlMode::PdDobFf));
    assert!(e.abs() < 1e-3, "pd+dob+ff ss_err {e}");
}

#[test]
fn dob_attenuates_the_10_hz_disturbance_as_1_over_abs_1_minus_q() {
    // Linear prediction: with P ~ Pn, the DOB multiplies the closed loop's disturbance response by
    // (1 - Q); so tone(PD) / tone(PD+DOB) = 1 / |1 - Q31(j w)| = 1.36 at 10 Hz, fc = 0.01 s.
    let pd = simulate(&cfg(ControlMode::Pd)).unwrap().metrics.tone_amp.unwrap();
    let dob = simulate(&cfg(ControlMode::PdDob)).unwrap().metrics.tone_amp.unwrap();
    let c = Config::default();
    let q = QFilter::q31(c.controller.q_filter_time_constant_s).response(c.disturbance.frequency_rad_per_s);
    let predicted = 1.0 / (Complex64::new(1.0, 0.0) - q).norm();
    let measured = pd / dob;
    assert!((measured - predicted).abs() < 0.05 * predicted, "attenuation {measured} vs {predicted}");
}

/// Growth factor of the link swing per 10 s, from the swing's peak in two 20 s windows.
fn swing_growth_per_10s(c: &Config) -> f64 {
    let r = simulate(c).unwrap();
    assert!(r.safety_stop.is_none(), "{:?}", r.safety_stop);
    let swing = |a: usize, b: usize| {
        let q: Vec<f64> = r.trace.rows(0)[a..b].iter().map(|row| row.q).collect();
        let mean = q.iter().sum::<f64>() / q.len() as f64;
        q.iter().map(|x| (x - mean).abs()).fold(0.0, f64::max)
    };
    let (early, late) = (swing(10_000, 30_000), swing(50_000, 70_000));
    (late / early).powf(1.0 / 4.0)
}

#[test]
fn pendulum_mode_grows_under_pd_dob_without_link_damping_and_decays_with_it() {
    let mut c = cfg(ControlMode::PdDob);
    c.disturbance.amplitude = 0.0;
    c.scenario.duration_s = 70.0;
    let undamped = swing_growth_per_10s(&c);
    // "Roughly doubles every 20 s": a factor of about 1.4 per 10 s.
    assert!(undamped > 1.3 && undamped < 1.6, "bl = 0: growth per 10 s {undamped}");
    c.joint.link_damping_nms_per_rad = 0.02; // just above the measured threshold of ~0.016
    let damped = swing_growth_per_10s(&c);
    assert!(damped < 0.98, "bl = 0.02: growth per 10 s {damped}");
}

#[test]
fn link_swings_at_the_pendulum_frequency_under_torque_control() {
    // Torque control holds tau ~ const, leaving the link a pendulum: w = sqrt(m g l / Jl).
    let mut c = cfg(ControlMode::PdDob);
    c.disturbance.amplitude = 0.0;
    c.scenario.duration_s = 20.0;
    let r = simulate(&c).unwrap();
    let q: Vec<f64> = r.trace.rows(0)[2_000..].iter().map(|row| row.q).collect();
    let mean = q.iter().sum::<f64>() / q.len() as f64;
    let crossings: Vec<usize> = (1..q.len()).filter(|&i| (q[i - 1] - mean) * (q[i] - mean) < 0.0).collect();
    let span_s = (crossings[crossings.len() - 1] - crossings[0]) as f64 * c.timing.period_s;
    let f = (crossings.len() - 1) as f64 / (2.0 * span_s);
    let j = &c.joint;
    let expected =
        (j.link_mass_kg * j.gravity_m_per_s2 * j.link_length_m / j.link_inertia_kgm2).sqrt() / std::f64::consts::TAU;
    assert!((f - expected).abs() < 0.03 * expected, "swing {f} Hz vs sqrt(mgl/Jl)/2pi = {expected} Hz");
}

#[test]
fn kd_zero_is_unstable_at_1_khz_and_default_gains_are_stable() {
    let mut c = cfg(ControlMode::Pd);
    c.disturbance.amplitude = 0.0;
    c.scenario.duration_s = 3.0;
    let stable = simulate(&c).unwrap();
    assert!(stable.safety_stop.is_none() && stable.metrics.max_abs_e.unwrap() < 2.5);
    c.controller.kd_s = 0.0;
    let r = simulate(&c).unwrap();
    let blew_up = r.safety_stop.is_some() || r.metrics.max_abs_e.unwrap() > 100.0;
    assert!(blew_up, "Kd = 0 stayed bounded: {:?}", r.metrics);
}

#[test]
fn one_full_period_of_delay_destabilises_the_default_gains() {
    for mode in [ControlMode::Pd, ControlMode::PdDob] {
        let mut c = cfg(mode);
        c.disturbance.amplitude = 0.0;
        c.scenario.duration_s = 3.0;
        c.scenario.command_delay_s = c.timing.period_s;
        let r = simulate(&c).unwrap();
        let blew_up = r.safety_stop.is_some() || r.metrics.max_abs_e.unwrap() > 20.0;
        assert!(blew_up, "{mode}: one period of delay stayed bounded: {:?}", r.metrics);
    }
}

#[test]
fn tracking_follows_eq_12_better_with_feedforward() {
    let mut c = cfg(ControlMode::PdDobFf);
    c.scenario.reference = Reference::Tracking;
    c.disturbance.amplitude = 0.0;
    c.joint.link_damping_nms_per_rad = 0.2;
    let ff = simulate(&c).unwrap().metrics.rms_e.unwrap();
    c.controller.mode = ControlMode::PdDob;
    let dob = simulate(&c).unwrap().metrics.rms_e.unwrap();
    assert!(ff < 0.05 * dob, "rms_e with ff {ff} vs without {dob}");
}

#[test]
fn runs_are_deterministic() {
    let c = cfg(ControlMode::PdDob);
    let a = simulate(&c).unwrap();
    let b = simulate(&c).unwrap();
    assert_eq!(a.trace, b.trace);
}

#[test]
fn analyzed_delay_margin_is_confirmed_by_simulate() {
    // flexjoint analyze's delay margin (exact for the linearised loop) against the nonlinear
    // simulation with that much command delay: 20 % below it the loop settles, 20 % above it the
    // torque loop diverges.
    for mode in [ControlMode::Pd, ControlMode::PdDob] {
        let mut c = cfg(mode);
        c.disturbance.amplitude = 0.0;
        c.scenario.duration_s = 3.0;
        let dm = flexjoint_sim::analysis::analyze(&c, mode).unwrap().delay_margin_s.unwrap();
        c.scenario.command_delay_s = 0.8 * dm;
        let below = simulate(&c).unwrap();
        assert!(
            below.safety_stop.is_none() && below.metrics.max_abs_e.unwrap() < 2.5,
            "{mode}: 0.8 x {dm} s: {:?}",
            below.metrics
        );
        c.scenario.command_delay_s = 1.2 * dm;
        let above = simulate(&c).unwrap();
        let diverged = above.safety_stop.is_some() || above.metrics.max_abs_e.unwrap() > 20.0;
        assert!(diverged, "{mode}: 1.2 x {dm} s stayed bounded: {:?}", above.metrics);
    }
}
