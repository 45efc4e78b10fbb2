//! The arm figures of docs/ARM.md §8 (Figs. 5–6 for the Panda) and §12 (the Cartesian tasks): regenerate with
//! `cargo test -p flexjoint --test arm_figures -- --ignored` (writes docs/figures/arm/*.png).

use flexjoint_common::config::{Config, ControlMode};
use flexjoint_plots::{Figure, Legend, Line, Panel, Stroke};
use flexjoint_sim::{Trace, simulate};
use std::path::Path;

fn column(tr: &Trace, v: &[f64], i: usize) -> Vec<f64> {
    tr.joint(v, i).collect()
}

#[test]
#[ignore = "writes the figures of docs/ARM.md into docs/figures/arm"]
fn panda_step_figures() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = root.join("docs/figures/arm");
    std::fs::create_dir_all(&out).unwrap();
    for (mode, file) in [
        (ControlMode::Pd, "panda_step_pd.png"),
        (ControlMode::PdDob, "panda_step_pd_dob.png"),
        (ControlMode::PdDobFf, "panda_step_pd_dob_ff.png"),
    ] {
        // The study of sim/tests/arm.rs: 1 Nm on joint 4 at 0.1 s, with and without the step.
        let mut cfg = Config::from_file(&root.join("config/panda-step.toml")).unwrap();
        cfg.arm.as_mut().unwrap().enforce_urdf_limits = false; // as the study (sim/tests/arm.rs)
        cfg.controller.mode = mode;
        cfg.scenario.step_nm = 1.0;
        cfg.scenario.arm_step_joint = Some(4);
        cfg.scenario.arm_step_time_s = 0.1;
        cfg.scenario.duration_s = 0.4;
        let with = simulate(&cfg).unwrap().trace;
        cfg.scenario.arm_step_joint = None;
        let without = simulate(&cfg).unwrap().trace;
        let t = &with.t_s;
        let delta = |v: fn(&Trace) -> &Vec<f64>, i: usize| -> Vec<f64> {
            column(&with, v(&with), i).iter().zip(column(&without, v(&without), i)).map(|(a, b)| a - b).collect()
        };
        let de = |i: usize| -> Vec<f64> {
            let (d, m) = (delta(|x| &x.tau_d_nm, i), delta(|x| &x.tau_nm, i));
            d.iter().zip(&m).map(|(a, b)| a - b).collect()
        };
        let step = Panel::new(
            "joint 4: Δτd (dashed) and Δτ (solid), with minus without the step",
            "time [s]",
            "joint torque [Nm]",
        )
        .line(Line::new("desired Δτd", t, &delta(|x| &x.tau_d_nm, 3), Stroke::Dashed, 0))
        .line(Line::new("measured Δτ", t, &delta(|x| &x.tau_nm, 3), Stroke::Solid, 1));
        let mut coupling =
            Panel::new("the other joints: tracking error caused by the step, Δe = Δ(τd − τ)", "time [s]", "Δe [Nm]")
                .legend(Legend::UpperRight);
        for (c, i) in [0usize, 1, 2, 4, 5, 6].into_iter().enumerate() {
            coupling = coupling.line(Line::new(&format!("joint {}", i + 1), t, &de(i), Stroke::Solid, c));
        }
        let mut torque = Panel::new("the coupling torque the step put on them, Δc", "time [s]", "Δc [Nm]")
            .legend(Legend::UpperRight);
        for (c, i) in [0usize, 1, 2, 4, 5, 6].into_iter().enumerate() {
            torque =
                torque.line(Line::new(&format!("joint {}", i + 1), t, &delta(|x| &x.coupling_nm, i), Stroke::Solid, c));
        }
        let fig = Figure::new(
            &format!("Panda, gravity-comp at the ready pose, 1 Nm step on joint 4 — {mode}"),
            vec![step, coupling, torque],
        );
        fig.render_png(&out.join(file)).unwrap();
    }
}

/// The Cartesian tasks of docs/ARM.md §12 under PD, PD+DOB and PD+DOB+FF (the studies of
/// sim/tests/impedance.rs): the 10 cm move of the flange, and the push 2 cm beyond a 5000 N/m
/// plane with K_x = 500 N/m.
#[test]
#[ignore = "writes the figures of docs/ARM.md into docs/figures/arm"]
fn panda_impedance_figures() {
    use flexjoint_common::config::{ArmScenario, ContactParams};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = root.join("docs/figures/arm");
    std::fs::create_dir_all(&out).unwrap();
    let modes = [ControlMode::Pd, ControlMode::PdDob, ControlMode::PdDobFf];
    let tip = |tr: &Trace, k: usize| [tr.tip_m[3 * k], tr.tip_m[3 * k + 1], tr.tip_m[3 * k + 2]];
    let tip_ref = |tr: &Trace, k: usize| [tr.tip_ref_m[3 * k], tr.tip_ref_m[3 * k + 1], tr.tip_ref_m[3 * k + 2]];

    // The move: 10 cm along y in 2 s from 0.5 s.
    let mut cfg = Config::from_file(&root.join("config/panda.toml")).unwrap();
    cfg.scenario.arm_scenario = ArmScenario::CartesianMove;
    cfg.scenario.tip_move_m = vec![0.0, 0.1, 0.0];
    (cfg.scenario.move_start_s, cfg.scenario.move_duration_s, cfg.scenario.duration_s) = (0.5, 2.0, 3.6);
    let mut path = Panel::new("the flange's y (reference dashed)", "time [s]", "y [m]").legend(Legend::LowerRight);
    let mut error = Panel::new("tip position error |x − x_ref|", "time [s]", "error [mm]").legend(Legend::UpperRight);
    for (c, mode) in modes.into_iter().enumerate() {
        cfg.controller.mode = mode;
        let tr = simulate(&cfg).unwrap().trace;
        let y: Vec<f64> = (0..tr.len()).map(|k| tip(&tr, k)[1]).collect();
        let e_mm: Vec<f64> = (0..tr.len())
            .map(|k| {
                let (a, b) = (tip(&tr, k), tip_ref(&tr, k));
                1e3 * ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
            })
            .collect();
        if c == 0 {
            let y_ref: Vec<f64> = (0..tr.len()).map(|k| tip_ref(&tr, k)[1]).collect();
            path = path.line(Line::new("reference", &tr.t_s, &y_ref, Stroke::Dashed, 3));
        }
        path = path.line(Line::new(&mode.to_string(), &tr.t_s, &y, Stroke::Solid, c));
        error = error.line(Line::new(&mode.to_string(), &tr.t_s, &e_mm, Stroke::Solid, c));
    }
    Figure::new("Panda, Cartesian impedance (K = 1000 N/m): a 10 cm minimum-jerk move in 2 s", vec![path, error])
        .render_png(&out.join("panda_cartesian_move.png"))
        .unwrap();

    // The push: a floor 5 cm below the flange, the reference 7 cm down (2 cm beyond it).
    let mut cfg = Config::from_file(&root.join("config/panda.toml")).unwrap();
    cfg.scenario.arm_scenario = ArmScenario::CartesianMove;
    cfg.scenario.tip_move_m = vec![0.0, 0.0, -0.07];
    (cfg.scenario.move_start_s, cfg.scenario.move_duration_s, cfg.scenario.duration_s) = (0.5, 2.0, 4.0);
    cfg.arm.as_mut().unwrap().cartesian.stiffness_n_per_m = 500.0;
    cfg.controller.mode = ControlMode::PdDobFf;
    // The flange at rest at the start pose: the first sample of any run.
    let [x0, y0, z0] = {
        let mut c = cfg.clone();
        c.scenario.duration_s = 0.01;
        tip(&simulate(&c).unwrap().trace, 0)
    };
    let floor = z0 - 0.05;
    cfg.plant.contact = Some(ContactParams {
        point_m: [x0, y0, floor],
        normal: [0.0, 0.0, 1.0],
        stiffness_n_per_m: 5000.0,
        damping_ns_per_m: 50.0,
    });
    cfg.validate().unwrap();
    let predicted = 500.0 * 5000.0 / (500.0 + 5000.0) * 0.02;
    let mut force = Panel::new(
        &format!("contact force (dashed: the impedance and the plane in series, {predicted:.2} N)"),
        "time [s]",
        "|F| [N]",
    )
    .legend(Legend::LowerRight);
    let mut depth = Panel::new("the flange below the plane", "time [s]", "penetration [mm]").legend(Legend::LowerRight);
    for (c, mode) in modes.into_iter().enumerate() {
        cfg.controller.mode = mode;
        let tr = simulate(&cfg).unwrap().trace;
        if c == 0 {
            force = force.line(Line::new("predicted", &tr.t_s, &vec![predicted; tr.len()], Stroke::Dashed, 3));
        }
        let pen_mm: Vec<f64> = (0..tr.len()).map(|k| 1e3 * (floor - tip(&tr, k)[2]).max(0.0)).collect();
        force = force.line(Line::new(&mode.to_string(), &tr.t_s, &tr.f_contact_n, Stroke::Solid, c));
        depth = depth.line(Line::new(&mode.to_string(), &tr.t_s, &pen_mm, Stroke::Solid, c));
    }
    Figure::new("Panda, Cartesian impedance (K = 500 N/m): a push 2 cm beyond a 5000 N/m plane", vec![force, depth])
        .render_png(&out.join("panda_push.png"))
        .unwrap();
}
