//! The arm figures of docs/ARM.md §8 (Figs. 5–6 for the Panda): regenerate with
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
